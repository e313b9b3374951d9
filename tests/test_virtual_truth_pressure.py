"""The truth pressure of the virtual experiment against closed-form references."""

import numpy as np
import pytest

from pde_granular import analytic_pressure_1d, diffusivity
from pde_granular.material import ATMOSPHERIC_PRESSURE as P0
from pde_granular.virtual.truth_pressure import TruthPressure, pressure_operator

P_IN = 2e5
H = 2.5e-3


def column(length=0.1, ny=4):
    nx = int(round(length / H))
    return (nx, ny), (np.arange(nx) + 0.5) * H


def run(shape, frames, porosity, substeps=4, **kw):
    tp = TruthPressure(shape, H, P_IN, substeps=substeps)
    for _ in range(frames):
        tp.advance(1e-3, porosity, **kw)
    return tp


def test_rigid_medium_matches_the_analytic_series():
    # eq:analytic with the faces at x = 0 and x = L, like the grid
    shape, x = column(0.2)
    tp = run(shape, 20, 0.56)
    ref = analytic_pressure_1d(x, 20e-3, 0.2, diffusivity(0.56), P_IN)
    assert np.abs(tp.pressure - ref[:, None]).max() / P_IN < 5e-4
    assert np.ptp(tp.pressure, axis=1).max() < 1e-6 * P_IN  # no spurious y dependence


def test_two_porosity_layers_carry_one_flux_in_steady_state():
    # steady flux form: K ∂p/∂x is one constant through layers of different φ
    shape, x = column(0.1)
    phi = np.where(x < 0.05, 0.56, 0.40)[:, None] * np.ones(shape)
    tp = run(shape, 200, phi, substeps=2)
    k1, k2 = (f * diffusivity(f) for f in (0.56, 0.40))
    # series resistances 0.05/k1 + 0.05/k2: the pressure at the interface x = 0.05
    p_mid = P_IN * (0.05 / k2) / (0.05 / k1 + 0.05 / k2)
    p_exact = np.where(x < 0.05, P_IN - (P_IN - p_mid) * x / 0.05,
                       p_mid * (0.1 - x) / 0.05)
    assert np.abs(tp.pressure[:, 0] - p_exact).max() / P_IN < 1e-6


def test_compaction_source_uses_the_absolute_pressure():
    # uniform ∇·v = s, no velocity: steady D p'' = (p + P0) s / φ, solved in cosh/sinh
    shape, x = column(0.1)
    phi, s, length = 0.5, -20.0, 0.1  # compaction raises the pressure
    tp = run(shape, 300, phi, substeps=2, divergence=np.full(shape, s))
    d = diffusivity(phi)
    k = np.sqrt(-s / (phi * d))
    # u = p + P0 solves u'' = −k² u with u(0) = p_in + P0, u(L) = P0
    a = P_IN + P0
    b = (P0 - a * np.cos(k * length)) / np.sin(k * length)
    exact = a * np.cos(k * x) + b * np.sin(k * x) - P0
    assert np.abs(tp.pressure[:, 0] - exact).max() / P_IN < 5e-4  # O(Δx²)
    # the P0 part matters: the same run with the overpressure alone differs clearly
    over = a - P0
    b0 = (0 - over * np.cos(k * length)) / np.sin(k * length)
    without_p0 = over * np.cos(k * x) + b0 * np.sin(k * x)
    assert np.abs(tp.pressure[:, 0] - without_p0).max() / P_IN > 1e-2


def test_upwind_advection_approaches_the_exact_advection_diffusion_profile():
    shape, x = column(0.1)
    phi, v, length = 0.5, 20.0, 0.1
    vel = np.zeros((2,) + shape)
    vel[0] = v
    tp = run(shape, 300, phi, substeps=2, velocity=vel)
    d = diffusivity(phi)
    pe = v * length / d
    exact = P_IN * (np.exp(pe) - np.exp(pe * x / length)) / (np.exp(pe) - 1)
    rigid = P_IN * (1 - x / length)
    err = np.abs(tp.pressure[:, 0] - exact).max()
    # first-order upwind: error of order v Δx / D of the advective correction
    assert err < 0.1 * np.abs(exact - rigid).max()


def test_channel_cells_are_held_at_the_injection_pressure():
    shape = (20, 10)
    mask = np.zeros(shape, bool)
    mask[:8, 4:6] = True
    a, b, index = pressure_operator(mask, 0.5, H, P_IN)
    assert a.shape == (int((~mask).sum()),) * 2 and np.all(index[mask] == -1)
    tp = TruthPressure(shape, H, P_IN)
    tp.set_channel_mask(mask)
    tp.advance(1e-3, 0.5)
    assert np.all(tp.pressure[mask] == P_IN)
    assert tp.pressure.max() <= P_IN * (1 + 1e-9) and tp.pressure.min() >= -1e-9 * P_IN
    with pytest.raises(ValueError, match="substeps"):
        TruthPressure(shape, H, P_IN, substeps=0)


def test_implicit_compaction_conductance_adds_to_the_diffusivity():
    # v = −α ∇p gives −(p + P0)/φ ∇·v = (1/φ) ∇·(α (p + P0) ∇p) + O(α|∇p|²): a
    # uniform conductance C makes eq:analytic hold with D_eff = (φ D + C)/φ
    shape, x = column(0.2)
    phi, extra = 0.56, 0.1  # m²/s
    tp = run(shape, 20, phi, compaction_conductance=np.full(shape, extra))
    d_eff = (phi * diffusivity(phi) + extra) / phi
    ref = analytic_pressure_1d(x, 20e-3, 0.2, d_eff, P_IN)
    assert np.abs(tp.pressure - ref[:, None]).max() / P_IN < 5e-4
    with pytest.raises(ValueError, match="non-negative"):
        pressure_operator(np.zeros(shape, bool), phi, H, P_IN,
                          compaction_conductance=-np.ones(shape))


def test_reordered_factorisation_matches_a_dense_solve_of_the_same_steps():
    # the frame's steps written out with the grid's own C-order numbering and solved
    # densely: the elimination order of the whole grid, reused as the channel grows,
    # must not change the answer beyond round-off
    rng = np.random.default_rng(3)
    shape = (24, 12)
    phi = 0.5 + 0.05 * rng.random(shape)
    vel = 0.5 * rng.standard_normal((2,) + shape)
    cond = 0.05 * rng.random(shape)
    tp = TruthPressure(shape, H, P_IN, substeps=3)
    ref = np.zeros(shape)
    mask = np.zeros(shape, bool)
    stepped = True
    for frame in range(4):
        mask[: 3 + 2 * frame, 5:7] = True
        tp.set_channel_mask(mask)
        ref[mask] = P_IN
        tp.advance(1e-3, phi, velocity=vel, compaction_conductance=cond)
        a, b, index = pressure_operator(mask, phi, H, P_IN, velocity=vel,
                                        compaction_conductance=cond)
        a = a.toarray()
        k = 1e-3 / 3
        implicit = np.eye(len(b)) - 0.5 * k * a
        p = ref[index >= 0]
        start = 2 if stepped else 0
        stepped = True  # the channel grows every frame
        for _ in range(2 * start):
            p = np.linalg.solve(implicit, p + 0.5 * k * b)
        for _ in range(3 - start):
            p = np.linalg.solve(implicit, (np.eye(len(b)) + 0.5 * k * a) @ p + k * b)
        ref[index >= 0] = p
        assert np.abs(tp.pressure - ref).max() / P_IN < 1e-12
