"""Compaction spreading of the forward model against the heat equation's exact solutions."""

import numpy as np
import pytest
from scipy.special import erf

from pde_granular.virtual.compressibility import compaction_fluxes
from pde_granular.virtual.granular_flow import _apply, flow_step

LOOSE = 0.44


def _spread(rho, mask, spacing, dt, steps, diffusivity):
    area = spacing[0] * spacing[1]
    for k in range(steps):
        fx, fy = compaction_fluxes(rho, mask, spacing, dt, diffusivity=diffusivity,
                                   loose_fraction=LOOSE, x_first=k % 2 == 0)
        rho = _apply(rho, fx, fy, area)
    return rho


def test_a_block_of_excess_at_a_wall_spreads_as_the_erf_solution():
    # e(x, 0) = e0 on x < a against the no-flux inlet wall: the exact solution with
    # its mirror image is e0/2 [erf((a − x)/√(4Dt)) + erf((a + x)/√(4Dt))]
    dx, D, T, a, e0 = 1e-3, 0.02, 0.02, 0.02, 0.1
    x = (np.arange(300) + 0.5) * dx
    rho = np.full((300, 3), LOOSE)
    rho[x < a] += e0
    dt = 2e-5
    out = _spread(rho, np.zeros(rho.shape, bool), (dx, dx), dt, int(round(T / dt)), D)
    s = np.sqrt(4 * D * T)
    exact = LOOSE + 0.5 * e0 * (erf((a - x) / s) + erf((a + x) / s))
    assert np.abs(out[:, 1] - exact).max() < 0.01 * e0
    # nothing moves across the flow: the lines are identical
    assert np.abs(out[:, 0] - out[:, 2]).max() < 1e-14


def test_a_point_excess_spreads_equally_along_both_axes():
    # the split step must not favour the axis swept first: a point excess in 2-D has
    # the variance 2 D t along x and along y
    n, dx, D, dt, steps = 121, 1e-3, 0.01, 1e-5, 200
    rho = np.full((n, n), LOOSE)
    rho[n // 2, n // 2] += 0.2
    out = _spread(rho, np.zeros(rho.shape, bool), (dx, dx), dt, steps, D)
    e = out - LOOSE
    x = (np.arange(n) - n // 2) * dx
    var_x = (e.sum(1) * x**2).sum() / e.sum()
    var_y = (e.sum(0) * x**2).sum() / e.sum()
    expected = 2 * D * dt * steps
    assert var_x == pytest.approx(expected, rel=0.02)
    assert var_y == pytest.approx(expected, rel=0.02)


def test_mass_is_conserved_and_the_channel_is_a_wall():
    rng = np.random.default_rng(3)
    rho = LOOSE + 0.15 * rng.random((60, 40))
    mask = np.zeros(rho.shape, bool)
    mask[30, :] = True  # a channel wall across the whole width
    rho[mask] = 0.0
    before_left = rho[:30].sum()
    out = _spread(rho, mask, (2e-3, 2.5e-3), 1e-3, 20, 0.5)  # τ = 125: far beyond explicit
    assert out.sum() == pytest.approx(rho.sum(), rel=1e-13)
    assert out[:30].sum() == pytest.approx(before_left, rel=1e-13)
    assert np.all(out[mask] == 0.0)
    # a maximum principle: the excess neither grows nor turns negative
    assert out[~mask].max() <= rho.max() + 1e-12
    assert out[~mask].min() >= LOOSE - 1e-12
    # far beyond the explicit limit the halves are flat
    assert np.ptp(out[:30]) < 1e-3


def test_a_packing_below_the_loose_fraction_neither_gives_nor_takes():
    # a dilated cell has lost its contact network: the excess of its neighbour cannot
    # spread into it, while two cells of the network share theirs
    rho = np.full((20, 1), LOOSE)
    rho[:5] = 0.3
    rho[5] = 0.6
    out = _spread(rho, np.zeros(rho.shape, bool), (1e-3, 1e-3), 1e-3, 5, 0.1)
    assert out.sum() == pytest.approx(rho.sum(), rel=1e-13)
    np.testing.assert_array_equal(out[:5], rho[:5])
    assert out[5, 0] < 0.6 and out[6, 0] > LOOSE


def test_flow_step_with_spreading_stays_below_the_packing_limit():
    # a pressure ramp drives the beads against the outlet: the spreading and the
    # projection together keep ρ ≤ 0.64 and the bead mass
    nx, ny, dx = 80, 20, 2.5e-3
    x = (np.arange(nx) + 0.5) * dx
    p = np.repeat((200e3 * (1 - x / (nx * dx)))[:, None], ny, axis=1)
    mask = np.zeros((nx, ny), bool)
    rho = np.full((nx, ny), LOOSE)
    total = rho.sum()
    for k in range(60):
        step = flow_step(rho, mask, mask, p, 0.0, dx, 1e-3, mobility=1e-6, p_in=200e3,
                         compaction_diffusivity=0.3, loose_fraction=LOOSE, x_first=k % 2 == 0)
        rho = step.solid_fraction
        assert rho.max() <= 0.64 + 1e-12
    assert rho.sum() == pytest.approx(total, rel=1e-12)
    # the compaction is spread: more than a few cells denser than the loose packing
    assert np.count_nonzero(rho[:, ny // 2] > LOOSE + 0.01) > 10
    assert np.all(np.isfinite(step.spreading_divergence))
