"""The fixed step of an explicit solver holds for every channel edge of the run."""

from __future__ import annotations

import numpy as np
import pytest

from pde_granular import HeleShawCell, PorePressurePDE
from pde_granular.app.solver_choice import choose_solver
from pde_granular.operators import THETA_MIN
from trackers.channel_mask import ChannelMaskTracker

CELL = HeleShawCell(length=0.06, width=0.03, spacing=2e-3)
P_IN, FRAME, N = 5e4, 1e-3, 4


def _masks_and_edges():
    """A finger that appears at frame 1; its free neighbours see the edge at θ_min."""
    masks = np.zeros((N,) + CELL.shape, bool)
    masks[1:, :10, 6:9] = True
    edges = np.full((N, 4) + CELL.shape, 0.5)
    edges[1:, 0, 10, 6:9] = THETA_MIN        # x− of the cells past the tip
    edges[1:, 3, :10, 5] = THETA_MIN         # y+ of the cells below the finger
    edges[1:, 2, :10, 9] = THETA_MIN         # y− of the cells above it
    return masks, edges


def _run(eq, masks, edges, dt, solver):
    tracker = ChannelMaskTracker(masks, FRAME, pde=eq, edge_fractions=edges)
    return eq.solve(eq.initial_state(), t_range=(0, (N - 1) * FRAME), dt=dt, solver=solver,
                    backend="numba", tracker=[tracker]).data


def test_stiffness_bounds_the_edges_the_run_will_set():
    masks, edges = _masks_and_edges()
    eq = PorePressurePDE(CELL, P_IN, 0.32, nonlinear=True)
    before = eq.stiffness()
    bound = eq.stiffness(edges)
    eq.set_channel_mask(masks[-1], edge_fractions=edges[-1])
    assert eq.stiffness() == pytest.approx(bound, rel=1e-12)
    assert bound > 2 * before           # the edges at θ_min more than double it


def test_euler_step_from_the_run_edges_stays_bounded():
    """Explicit Euler on the ideal-gas form (the exponential solver needs a rate affine
    in P): the step chosen from the state at t = 0 diverges once the close edges
    appear; the step chosen with the run's edges stays in [0, p_in]."""
    masks, edges = _masks_and_edges()
    eq = PorePressurePDE(CELL, P_IN, 0.32, nonlinear=True)
    solver, dt, _ = choose_solver(eq, FRAME, edge_fractions=edges)
    assert solver == "euler"
    field = _run(eq, masks, edges, dt, solver)
    assert np.isfinite(field).all()
    assert field.min() >= -1e-9 * P_IN and field.max() <= P_IN * (1 + 1e-9)
    # the step of the state at t = 0 alone
    eq0 = PorePressurePDE(CELL, P_IN, 0.32, nonlinear=True)
    _, dt0, _ = choose_solver(eq0, FRAME)
    assert dt0 > 2 * dt
    with np.errstate(all="ignore"):
        try:
            unstable = _run(eq0, masks, edges, dt0, solver)
        except Exception:       # py-pde may stop on the non-finite state itself
            return
    assert not (np.isfinite(unstable).all() and np.abs(unstable).max() <= P_IN * 1.01)
