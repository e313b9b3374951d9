"""Channel growth of the virtual experiment: the linear A3 law on disordered thresholds."""

from collections import deque

import numpy as np
import pytest

from pde_granular.geometry import HeleShawCell
from pde_granular.references.steady import steady_pressure
from pde_granular.virtual.growth import (
    advance_interface,
    interface_cells,
    interface_speed,
    mean_interface_speed,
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


def test_threshold_field_is_flat_between_min_and_max():
    rng = np.random.default_rng(1)
    thr = threshold_field((200, 100), rng, minimum=1.0e6, maximum=1.5e6)
    assert thr.min() >= 1.0e6 and thr.max() <= 1.5e6
    # flat distribution: mean and variance W²/12
    assert thr.mean() == pytest.approx(1.25e6, rel=2e-3)
    assert thr.std() == pytest.approx(0.5e6 / np.sqrt(12), rel=2e-2)
    with pytest.raises(ValueError, match="maximum"):
        threshold_field((4, 4), rng, minimum=3.0, maximum=1.0)
    with pytest.raises(TypeError, match="rng"):
        threshold_field((4, 4), 0)


def test_interface_includes_inlet_column_and_channel_neighbours():
    mask = np.zeros((6, 5), dtype=bool)
    mask[0:3, 2] = True
    itf = interface_cells(mask)
    assert itf[0].sum() == 4  # the rest of the inlet column
    assert itf[3, 2] and itf[1, 1] and itf[1, 3] and not itf[4, 2]
    assert not (itf & mask).any()


def test_interface_speed_is_linear_in_the_excess_gradient():
    # a linear pressure along x: |∇P| is the same everywhere, so v = α (G − c)₊
    x = CELL.x[:, None] * np.ones(CELL.shape)
    grad = 1.0e6
    p = P_IN - grad * x
    rng = np.random.default_rng(2)
    thr = rng.uniform(0.5e6, 1.5e6, CELL.shape)
    mask = np.zeros(CELL.shape, bool)
    speed, g = interface_speed(p, mask, thr, DX, P_IN, mobility=4e-7)
    np.testing.assert_allclose(g[1:-1], grad, rtol=1e-12)
    itf = interface_cells(mask)
    np.testing.assert_allclose(speed[itf], 4e-7 * np.clip(grad - thr[itf], 0, None), rtol=1e-12)
    assert not speed[~itf].any()


def test_cells_invaded_per_frame_follow_speed_and_frame_time():
    # uniform excess gradient at the inlet column: each cell needs Δx / v to fill
    x = CELL.x[:, None] * np.ones(CELL.shape)
    grad, thr, alpha = 2.0e6, 1.0e6, 5e-7
    p = P_IN - grad * x
    v = alpha * (grad - thr)  # 0.5 m/s -> 10 ms per 5 mm cell
    mask = np.zeros(CELL.shape, bool)
    fill = np.zeros(CELL.shape)
    n_frames = 0
    while not mask.any():
        step = advance_interface(mask, fill, p, thr, DX, P_IN, 1e-3, mobility=alpha)
        mask, fill = step.mask, step.fill
        n_frames += 1
    assert n_frames == pytest.approx(DX / v / 1e-3, abs=1)
    assert mask[0].all() and mask.sum() == CELL.shape[1]
    # a faster law invades more cells in one frame: sub-steps carry growth on
    fast = advance_interface(np.zeros(CELL.shape, bool), np.zeros(CELL.shape), p, thr, DX,
                             P_IN, 1e-3, mobility=1e-5)
    assert fast.substeps > 1 and fast.mask[:2].all()
    # blocked cells never open
    block = np.zeros(CELL.shape, bool)
    block[0, :5] = True
    blocked = advance_interface(np.zeros(CELL.shape, bool), np.zeros(CELL.shape), p, thr, DX,
                                P_IN, 1e-3, mobility=1e-5, blocked=block)
    assert not blocked.mask[0, :5].any() and blocked.mask[0, 5:].all()


def test_growth_depends_on_injection_pressure_and_stays_connected():
    rng = np.random.default_rng(3)
    thr = threshold_field(CELL.shape, rng, minimum=2e5, maximum=1.5e6)
    grown = {}
    for p_in in (5e4, 2e5):
        mask = np.zeros(CELL.shape, bool)
        fill = np.zeros(CELL.shape)
        for _ in range(30):
            p = steady_pressure(CELL, p_in, mask).data
            step = advance_interface(mask, fill, p, thr, DX, p_in, 1e-3, mobility=5e-7)
            assert np.all(step.mask >= mask)  # only grows
            mask, fill = step.mask, step.fill
            assert connected_to_inlet(mask)
        grown[p_in] = int(mask.sum())
    assert grown[2e5] > 2 * max(grown[5e4], 1)


def test_disorder_average_of_the_linear_law_is_quadratic_in_band_and_linear_above():
    # eq:DBM_4 and eq:DBM_5 against a Monte-Carlo average over the flat thresholds
    rng = np.random.default_rng(5)
    lo, hi, alpha = 1e5, 1e6, 1e-6
    c = rng.uniform(lo, hi, 400_000)
    for g in (3e5, 7e5, 2e6, 5e6):
        mc = alpha * np.clip(g - c, 0, None).mean()
        assert mean_interface_speed(g, alpha, lo, hi) == pytest.approx(mc, rel=5e-3)
    # effective exponent: d ln v / d ln(G − ∇P_min) is 2 in the band, → 1 far above
    g = np.array([4e5, 4.4e5])
    v = mean_interface_speed(g, alpha, lo, hi)
    assert np.diff(np.log(v)) / np.diff(np.log(g - lo)) == pytest.approx(2.0, rel=1e-9)
    g = np.array([1e8, 1.1e8])
    v = mean_interface_speed(g, alpha, lo, hi)
    assert np.diff(np.log(v)) / np.diff(np.log(g)) == pytest.approx(1.0, abs=0.01)
