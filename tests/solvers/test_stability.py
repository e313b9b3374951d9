"""Stability of the exponential solver across the physical and numerical range.

Every case asserts a finite field inside its physical bounds at every interrupt and,
where a steady state exists, convergence to it. The steady reference is a sparse
direct solve of the PDE's own affine rate, assembled column by column from its numpy
reference implementation (so it shares no code with the compiled sweeps).
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from pde import ScalarField
from pde.trackers.base import TrackerBase

from pde_granular import HeleShawCell
from pde_granular.pdes import PorePressurePDE
import pde_granular.solvers  # noqa: F401 - registers solver="exponential"
from trackers import ChannelMaskTracker

TOL = 1e-8


class BoundsRecorder(TrackerBase):
    """Min, max and NaN check of the state at every interrupt."""

    def __init__(self, interval):
        super().__init__(interrupts=interval)
        self.lo, self.hi, self.finite, self.calls = np.inf, -np.inf, True, 0

    def handle(self, field, t):
        data = field.data
        self.finite &= bool(np.isfinite(data).all())
        self.lo = min(self.lo, float(data.min()))
        self.hi = max(self.hi, float(data.max()))
        self.calls += 1


def steady_state(eq: PorePressurePDE) -> np.ndarray:
    """Solve r(P) = 0 on the free cells with r assembled from the numpy rate."""
    grid = eq.cell.grid
    shape = eq.cell.shape
    mask = np.array(eq.channel_mask)

    def rate(P):
        P = P.copy()
        P[mask] = eq.p_in
        return eq.evolution_rate(ScalarField(grid, P)).data

    free = np.flatnonzero(~mask.ravel())
    base = np.where(mask, eq.p_in, 0.0)
    b = rate(base).ravel()[free]
    cols = []
    for idx in free:
        e = base.copy().ravel()
        e[idx] = 1.0
        cols.append(rate(e.reshape(shape)).ravel()[free] - b)
    A = sp.csc_matrix(np.array(cols).T)
    P = np.full(shape, eq.p_in)
    P.ravel()[free] = spla.spsolve(A, -b)
    return P


def explicit_limit(eq) -> float:
    return 2.0 / eq.stiffness()


def evolve(eq, interval, t_end, masks=None, tolerance=TOL):
    rec = BoundsRecorder(interval)
    trackers = [rec]
    if masks is not None:
        trackers.append(ChannelMaskTracker(masks, interval, pde=eq, hold_last=True))
    state = eq.initial_state()
    result, info = eq.solve(state, t_range=t_end, solver="exponential", tolerance=tolerance,
                            tracker=trackers, ret_info=True)
    return result.data, rec, info["solver"]


def assert_bounded(rec, lo, hi, p_in):
    assert rec.finite
    assert rec.lo >= lo - 1e-12 * p_in
    assert rec.hi <= hi + 1e-12 * p_in


CELL = HeleShawCell(length=0.04, width=0.02, spacing=2e-3)  # 20 x 10


def settle_time(eq) -> float:
    """Time after which the slowest mode has decayed by e^-40."""
    return 40.0 * eq.cell.length**2 / (np.pi**2 * eq.diffusivity_value)


@pytest.mark.parametrize("factor", [10, 100, 1e3, 1e4])
def test_steps_far_beyond_explicit_limit(factor):
    eq = PorePressurePDE(CELL, 1e5, 0.32)
    interval = factor * explicit_limit(eq)
    t_end = max(settle_time(eq), 5 * interval)
    t_end = interval * np.ceil(t_end / interval)
    P, rec, info = evolve(eq, interval, t_end)
    assert_bounded(rec, 0.0, 1e5, 1e5)
    assert rec.calls >= 5
    np.testing.assert_allclose(P, steady_state(eq), atol=1e-7 * 1e5)


@pytest.mark.parametrize("diffusivity", [1e-4, 1e-2, 10.0])
def test_diffusivity_range(diffusivity):
    eq = PorePressurePDE(CELL, 1e5, diffusivity)
    P, rec, _ = evolve(eq, settle_time(eq) / 20, settle_time(eq))
    assert_bounded(rec, 0.0, 1e5, 1e5)
    np.testing.assert_allclose(P, steady_state(eq), atol=1e-7 * 1e5)


@pytest.mark.parametrize("porosity", [0.05, 0.56, 0.95])
def test_porosity_range(porosity):
    eq = PorePressurePDE(CELL, 1e5, None, porosity=porosity)  # Carman–Kozeny D
    P, rec, _ = evolve(eq, settle_time(eq) / 10, settle_time(eq))
    assert_bounded(rec, 0.0, 1e5, 1e5)
    np.testing.assert_allclose(P, steady_state(eq), atol=1e-7 * 1e5)


@pytest.mark.parametrize("p_in", [1e3, 1e7])
def test_inlet_pressure_range(p_in):
    eq = PorePressurePDE(CELL, p_in, 0.32)
    P, rec, _ = evolve(eq, 1e-3, 1e-3 * np.ceil(settle_time(eq) / 1e-3))
    assert_bounded(rec, 0.0, p_in, p_in)
    np.testing.assert_allclose(P, steady_state(eq), atol=1e-7 * p_in)


@pytest.mark.parametrize("coverage", [0.0, 0.5, 0.99])
def test_mask_coverage(coverage):
    nx, ny = CELL.shape
    mask = np.zeros(CELL.shape, dtype=bool)
    n_masked = int(round(coverage * nx * ny))
    # fill columns from the inlet: the 99 % mask leaves two free cells at the outlet
    mask.ravel()[:n_masked] = True
    eq = PorePressurePDE(CELL, 1e5, 0.32, channel_mask=mask)
    P, rec, _ = evolve(eq, 1e-3, 1e-3 * np.ceil(settle_time(eq) / 1e-3), masks=mask[None])
    assert_bounded(rec, 0.0, 1e5, 1e5)
    assert np.all(P[mask] == 1e5)
    np.testing.assert_allclose(P, steady_state(eq), atol=1e-7 * 1e5)


def test_mask_appears_and_vanishes():
    nx, ny = CELL.shape
    finger = np.zeros(CELL.shape, dtype=bool)
    finger[: nx - 2, ny // 2 - 1 : ny // 2 + 1] = True
    empty = np.zeros_like(finger)
    masks = np.array([finger, empty] * 5 + [empty])
    eq = PorePressurePDE(CELL, 1e5, 0.32)
    interval = 1e-4  # 160 x the explicit limit, a mask change at every interrupt
    t_end = 11 * interval + settle_time(eq)
    P, rec, info = evolve(eq, interval, interval * np.ceil(t_end / interval), masks=masks)
    assert_bounded(rec, 0.0, 1e5, 1e5)
    assert info["clipped_max"] < TOL  # the projection only trims round-off
    np.testing.assert_allclose(P, steady_state(eq), atol=1e-7 * 1e5)


@pytest.mark.parametrize(
    "cell",
    [
        HeleShawCell(length=0.04, width=2e-3, spacing=2e-3),  # one cell wide
        HeleShawCell(length=2e-3, width=0.02, spacing=2e-3),  # one cell long
        HeleShawCell(length=0.04, width=0.02, spacing=(1e-3, 4e-3)),  # Δx ≠ Δy
        HeleShawCell(length=0.04, width=0.02, spacing=(4e-3, 1e-3)),
    ],
    ids=["one-wide", "one-long", "dx<dy", "dx>dy"],
)
def test_degenerate_and_anisotropic_cells(cell):
    eq = PorePressurePDE(cell, 1e5, 0.32)
    settle = 40.0 * cell.length**2 / (np.pi**2 * 0.32)
    P, rec, _ = evolve(eq, settle / 10, settle)
    assert_bounded(rec, 0.0, 1e5, 1e5)
    np.testing.assert_allclose(P, steady_state(eq), atol=1e-7 * 1e5)
    np.testing.assert_allclose(P, 1e5 * (1 - cell.x / cell.length)[:, None] + 0 * P, atol=1e-7 * 1e5)


def test_strong_advection():
    v = np.zeros((2,) + CELL.shape)
    v[0] = 20.0  # m/s downstream: cell Péclet 20 * 2e-3 / 1e-3 = 40
    v[1, :, : CELL.shape[1] // 2] = 5.0
    eq = PorePressurePDE(CELL, 1e5, 1e-3, velocity=v, compaction=False)
    interval = 100 * explicit_limit(eq)
    t_end = interval * 60
    P, rec, info = evolve(eq, interval, t_end, tolerance=1e-9)
    assert info["uniformization_intervals"] > 0  # non-real spectrum detected
    assert_bounded(rec, 0.0, 1e5, 1e5)
    np.testing.assert_allclose(P, steady_state(eq), atol=1e-6 * 1e5)


@pytest.mark.parametrize("sign", [+1, -1], ids=["sink", "source"])
def test_strong_compaction(sign):
    """∇·v > 0 drains pressure; ∇·v < 0 (compaction) feeds it above the Laplace field.

    The source carries the absolute pressure P + P0, so a strong sink drains the gas
    towards vacuum (P → −P0, never below) and a source lifts P even where it is zero.
    """
    x = CELL.x[:, None] + 0 * CELL.y[None, :]
    v = np.zeros((2,) + CELL.shape)
    rate = 2e3 if sign > 0 else 0.5 * np.pi**2 * 0.32 / CELL.length**2 * 0.56  # 1/s
    v[0] = sign * rate * x  # ∇·v = ±rate, uniform
    eq = PorePressurePDE(CELL, 1e5, 0.32, velocity=v, advection=False, porosity=0.56)
    steady = steady_state(eq)
    settle = 80.0 * CELL.length**2 / (np.pi**2 * 0.32)
    P, rec, info = evolve(eq, settle / 20, settle)
    assert rec.finite
    if sign > 0:
        # absolute pressure stays non-negative; the sink never lifts P above p_in
        assert rec.lo >= -eq.p0 and rec.hi <= 1e5
        assert steady.min() < -0.5 * eq.p0  # the sink really pulls below atmospheric
    else:
        # starts at 0 and only rises towards the steady field
        assert rec.lo >= 0.0 and rec.hi <= steady.max() * (1 + 1e-9)
        assert steady.max() > 1.01e5  # the source really lifts P above p_in
    assert info["clipped_max"] < 1e-6  # the projection is not doing the work
    np.testing.assert_allclose(P, steady, atol=1e-6 * 1e5)
