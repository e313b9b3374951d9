"""Mask updates done incrementally give the operator and state built from scratch.

``PorePressurePDE.set_channel_mask`` recomputes the channel-edge terms only around
the cells whose mask value changed (``pde_granular.pdes._edges``). These tests hold
the result, after every update of a sequence, against the whole-grid numpy formula
of eq:channeledge, and the solver's state against runs that build a new PDE for every
frame.
"""

import numpy as np
import pytest
from conftest import growing_finger_masks

from pde_granular import HeleShawCell, PorePressurePDE
from pde_granular.operators import check_edge_fractions, masked_neighbours
from trackers import ChannelMaskTracker

P_IN, D, FRAME = 1e5, 0.32, 1e-3


@pytest.fixture
def cell():
    return HeleShawCell(length=0.06, width=0.032, spacing=2e-3)


def scratch_terms(cell, mask, edge_fractions=None):
    """(edge_extra, Gershgorin excess) of one mask, array-wise over the whole grid."""
    theta = check_edge_fractions(edge_fractions, cell.shape)
    dx, dy = cell.spacings
    h2 = np.array([dx**2, dx**2, dy**2, dy**2])[:, None, None]
    touching = masked_neighbours(mask)
    extra = np.where(touching, (1.0 / theta - 1.0) / h2, 0.0).sum(0)
    excess = np.where(touching, (1.0 / theta - 2.0) / h2, 0.0).sum(0)
    inlet = np.where(mask[0], 0.0, (1.0 / theta[0, 0] - 2.0) / dx**2)
    extra[0] += inlet
    excess[0] += inlet
    return extra, max(0.0, float(excess.max()))


def mask_sequence(cell, rng):
    """A growing finger, then masks that shrink, jump and touch every wall."""
    grow = list(growing_finger_masks(cell.shape, 12, seed=4))
    jumps = [rng.random(cell.shape) < p for p in (0.05, 0.3, 0.6)]
    walls = np.zeros(cell.shape, bool)
    walls[0] = walls[-1] = True
    walls[:, 0] = walls[:, -1] = True
    return grow + [grow[5], np.zeros(cell.shape, bool)] + jumps + [walls, grow[-1]]


def test_each_update_equals_the_whole_grid_formula(cell):
    rng = np.random.default_rng(16)
    eq = PorePressurePDE(cell, P_IN, D)
    for k, mask in enumerate(mask_sequence(cell, rng)):
        # θ of an image on some frames (a close edge raises the stiffness), the faces
        # on the others: both the incremental and the rebuilding path are taken
        theta = rng.uniform(0.05, 1.0, (4,) + cell.shape) if k % 4 == 3 else None
        eq.set_channel_mask(mask, edge_fractions=theta)
        extra, excess = scratch_terms(cell, mask, theta)
        np.testing.assert_array_equal(eq.channel_mask, mask)
        np.testing.assert_array_equal(eq.edge_fractions, check_edge_fractions(theta, cell.shape))
        np.testing.assert_array_equal(eq.edge_extra, extra)  # bit for bit
        assert eq._edge_excess == excess
        if theta is not None:
            assert excess > 0  # the case where the stiffness depends on the update
        fresh = PorePressurePDE(cell, P_IN, D, channel_mask=mask, edge_fractions=theta)
        assert eq.stiffness() == fresh.stiffness()


def test_compiled_rate_after_updates_equals_a_fresh_pde(cell):
    rng = np.random.default_rng(3)
    eq = PorePressurePDE(cell, P_IN, D)
    kernel = eq.make_rate_kernel()
    P = rng.uniform(0.0, P_IN, cell.shape)
    got, want = np.empty(cell.shape), np.empty(cell.shape)
    for mask in mask_sequence(cell, rng):
        eq.set_channel_mask(mask)
        fresh = PorePressurePDE(cell, P_IN, D, channel_mask=mask)
        kernel(P, got)
        fresh.make_rate_kernel()(P, want)
        np.testing.assert_array_equal(got, want)


def test_solver_state_equals_one_fresh_pde_per_frame(cell):
    """The tracker's incremental updates against a new PDE (and solver) per frame."""
    masks = growing_finger_masks(cell.shape, 10, seed=7)
    eq = PorePressurePDE(cell, P_IN, D)
    tracked = eq.solve(eq.initial_state(), t_range=len(masks) * FRAME, solver="exponential",
                       tolerance=1e-6, parallel=False,
                       tracker=[ChannelMaskTracker(masks, FRAME, pde=eq)])
    state = None
    for k, mask in enumerate(masks):
        fresh = PorePressurePDE(cell, P_IN, D, channel_mask=mask)
        if state is None:
            state = fresh.initial_state()
        state.data[mask] = P_IN
        state = fresh.solve(state, t_range=(k * FRAME, (k + 1) * FRAME), solver="exponential",
                            tolerance=1e-6, parallel=False, tracker=None)
    # the interval ends are sums of frames in one run and products in the other, so
    # the propagators may differ in the last bits of τ
    np.testing.assert_allclose(tracked.data, state.data, rtol=0, atol=1e-11 * P_IN)
    assert np.abs(state.data).max() > 0.1 * P_IN


def test_a_rejected_update_leaves_the_pde_unchanged(cell):
    eq = PorePressurePDE(cell, P_IN, D, channel_mask=growing_finger_masks(cell.shape, 3)[-1])
    before = (eq.channel_mask.copy(), eq.edge_fractions.copy(), eq.edge_extra.copy())
    bad = np.full((4,) + cell.shape, 0.5)
    bad[2, 3, 4] = 0.0
    with pytest.raises(ValueError, match="edge_fractions"):
        eq.set_channel_mask(np.ones(cell.shape, bool), edge_fractions=bad)
    for a, b in zip(before, (eq.channel_mask, eq.edge_fractions, eq.edge_extra)):
        np.testing.assert_array_equal(a, b)


def test_incremental_kernel_equals_rebuild_with_close_edges(cell):
    """The update kernel with any fixed θ (the PDE uses it with θ = 1/2 only), where
    the largest Gershgorin excess can move or vanish between masks."""
    from pde_granular.pdes import _edges

    rng = np.random.default_rng(9)
    theta = check_edge_fractions(rng.uniform(0.05, 1.0, (4,) + cell.shape), cell.shape)
    hx2, hy2 = cell.spacings[0] ** 2, cell.spacings[1] ** 2
    live = np.zeros(cell.shape, bool)
    extra, excess = np.zeros(cell.shape), np.zeros(cell.shape)
    largest = _edges.rebuild_edge_terms(live, theta, hx2, hy2, extra, excess)
    changed = np.empty(live.size, dtype=np.int64)
    drops = 0
    for mask in mask_sequence(cell, rng):
        before, n_diff = largest, int(np.count_nonzero(live != mask))
        n, largest = _edges.update_edge_terms(live, mask, theta, hx2, hy2, extra, excess,
                                              largest, changed)
        want_extra, want_excess = np.zeros(cell.shape), np.zeros(cell.shape)
        want = _edges.rebuild_edge_terms(mask, theta, hx2, hy2, want_extra, want_excess)
        assert n == n_diff
        np.testing.assert_array_equal(live, mask)
        np.testing.assert_array_equal(extra, want_extra)
        np.testing.assert_array_equal(excess, want_excess)
        assert largest == want == scratch_terms(cell, mask, theta)[1]
        drops += largest < before
    assert drops >= 1  # the maximum was lost and had to be found again
