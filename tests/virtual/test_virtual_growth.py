"""Channel growth of the virtual experiment (thresholded DBM, appendix A3)."""

from collections import deque

import numpy as np
import pytest

from pde_granular.geometry import HeleShawCell
from pde_granular.references.steady import steady_pressure
from pde_granular.virtual.growth import (
    grow_channel,
    growth_drive,
    growth_probabilities,
    growth_step,
    interface_cells,
    threshold_field,
)

P_IN = 2e5
CELL = HeleShawCell(length=0.2, width=0.1, spacing=5e-3)  # 40 x 20 cells
DX = 5e-3


def connected_to_inlet(mask: np.ndarray) -> bool:
    """Breadth-first search over faces from the inlet column (independent check)."""
    nx, ny = mask.shape
    seen = np.zeros_like(mask)
    queue = deque((0, j) for j in range(ny) if mask[0, j])
    for i, j in queue:
        seen[i, j] = True
    while queue:
        i, j = queue.popleft()
        for a, b in ((i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)):
            if 0 <= a < nx and 0 <= b < ny and mask[a, b] and not seen[a, b]:
                seen[a, b] = True
                queue.append((a, b))
    return bool(np.array_equal(seen, mask))


def grow_in_laplace_field(eta, seed, n_cells=80, rate=2.0, mean=2e5, width=4e5):
    """Grow a channel in the steady pressure of the current channel, step by step."""
    rng = np.random.default_rng(seed)
    thr = threshold_field(CELL.shape, rng, mean=mean, width=width)
    mask = np.zeros(CELL.shape, dtype=bool)
    history = [mask]
    while mask.sum() < n_cells:
        p = steady_pressure(CELL, P_IN, mask).data
        mask = growth_step(mask, p, thr, DX, P_IN, rng, rate=rate, eta=eta)
        history.append(mask)
    return history


def tips(mask: np.ndarray) -> int:
    """Channel cells with exactly one channel neighbour, away from the inlet column."""
    pad = np.pad(mask, 1)
    n = pad[:-2, 1:-1].astype(int) + pad[2:, 1:-1] + pad[1:-1, :-2] + pad[1:-1, 2:]
    t = mask & (n == 1)
    t[0] = False
    return int(t.sum())


def test_threshold_field_is_flat_between_min_and_max():
    rng = np.random.default_rng(1)
    thr = threshold_field((200, 100), rng, mean=1.25e6, width=0.5e6)
    assert thr.min() >= 1.0e6 and thr.max() <= 1.5e6
    # flat distribution: mean and variance W²/12
    assert thr.mean() == pytest.approx(1.25e6, rel=2e-3)
    assert thr.std() == pytest.approx(0.5e6 / np.sqrt(12), rel=2e-2)
    with pytest.raises(ValueError, match="width"):
        threshold_field((4, 4), rng, mean=1.0, width=3.0)
    with pytest.raises(TypeError, match="rng"):
        threshold_field((4, 4), 0)


def test_interface_includes_inlet_column_and_channel_neighbours():
    mask = np.zeros((6, 5), dtype=bool)
    mask[0:3, 2] = True
    itf = interface_cells(mask)
    assert itf[0].sum() == 4  # the rest of the inlet column
    assert itf[3, 2] and itf[1, 1] and itf[1, 3] and not itf[4, 2]
    assert not (itf & mask).any()


def test_channel_only_grows_and_stays_connected_to_inlet():
    history = grow_in_laplace_field(eta=1.0, seed=3)
    assert history[-1].sum() >= 80
    for before, after in zip(history, history[1:]):
        assert not (before & ~after).any()
        assert connected_to_inlet(after)


def test_growth_picks_cells_with_probability_of_excess_gradient_to_eta():
    # P = p_in − g_j x: uniform gradient g_j along x in each row, one row three times
    # stronger. On the inlet column the central difference against the face value is
    # exactly g_j along x, plus a y part from the row-to-row change of P at x = dx/2.
    nx, ny = CELL.shape
    g = np.full(ny, 1e6)
    g[7] = 3e6
    x = CELL.x
    p = P_IN - np.outer(x, g)
    thr = 0.5e6
    gpad = np.concatenate([[g[0]], g, [g[-1]]])
    gy = (gpad[2:] - gpad[:-2]) * (0.5 * DX) / (2 * DX)
    expected_drive = np.hypot(g, gy) - thr
    eta = 2.0
    expected = expected_drive**eta / np.sum(expected_drive**eta)

    mask = np.zeros(CELL.shape, dtype=bool)
    drive = growth_drive(p, mask, thr, DX, P_IN)
    np.testing.assert_allclose(drive[0], expected_drive, rtol=1e-12)
    assert not drive[1:].any()
    rng = np.random.default_rng(0)
    n_trials = 4000
    counts = np.zeros(ny)
    for _ in range(n_trials):
        new = grow_channel(mask, drive, 1, rng, eta=eta)
        counts += new[0]
    freq = counts / n_trials
    assert np.argmax(freq) == 7
    sigma = np.sqrt(expected * (1 - expected) / n_trials)
    assert np.all(np.abs(freq - expected) < 4 * sigma + 1e-3)


def test_no_growth_below_threshold_and_only_above_it():
    p = steady_pressure(CELL, P_IN).data  # |∇P| = p_in / L = 1e6 Pa/m everywhere
    rng = np.random.default_rng(5)
    mask = np.zeros(CELL.shape, dtype=bool)
    for _ in range(50):
        mask = growth_step(mask, p, 1.01e6, DX, P_IN, rng, rate=5, eta=1)
    assert not mask.any()
    # half of the inlet rows below threshold: growth only in the other half
    thr = np.full(CELL.shape, 0.5e6)
    thr[:, :10] = 1.5e6
    for _ in range(20):
        mask = growth_step(mask, p, thr, DX, P_IN, rng, rate=3, eta=1)
    assert mask.any()
    assert not mask[:, :10].any()


def test_eta_two_grows_fewer_branches_than_eta_one():
    reach = {1.0: [], 2.0: []}
    n_tips = {1.0: [], 2.0: []}
    for eta in reach:
        for seed in range(8):
            m = grow_in_laplace_field(eta, seed)[-1]
            reach[eta].append(np.flatnonzero(m.any(axis=1)).max())
            n_tips[eta].append(tips(m) / m.sum())
    # DBM with η = 2 concentrates growth on the most advanced tips: for the same area
    # the channel reaches further and has fewer branch ends per cell
    assert np.mean(reach[2.0]) > 1.2 * np.mean(reach[1.0])
    assert np.mean(n_tips[2.0]) < np.mean(n_tips[1.0])


def test_growth_is_reproducible_for_a_seed():
    a = grow_in_laplace_field(2.0, 11, n_cells=40)
    b = grow_in_laplace_field(2.0, 11, n_cells=40)
    c = grow_in_laplace_field(2.0, 12, n_cells=40)
    assert len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.array_equal(a[-1], c[-1])


def test_probabilities_and_bad_input():
    d = np.array([[0.0, 1.0], [2.0, 0.0]])
    np.testing.assert_allclose(growth_probabilities(d, 2), [[0, 0.2], [0.8, 0]])
    assert not growth_probabilities(np.zeros((2, 2)), 1).any()
    with pytest.raises(TypeError, match="boolean"):
        interface_cells(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="n_cells"):
        grow_channel(np.zeros((3, 3), bool), np.ones((3, 3)), -1, np.random.default_rng())
    with pytest.raises(ValueError, match="eta"):
        growth_probabilities(d, 0)
