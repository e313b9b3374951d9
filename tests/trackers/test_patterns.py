"""Channel tip, length, finger count and box-counting dimension on shapes of known truth."""

import math

import numpy as np
import pytest

from trackers.patterns import (
    box_counting_dimension,
    channel_length,
    channel_tip,
    finger_count,
    inlet_connected_channel,
)


def sierpinski_carpet(level):
    m = np.ones((1, 1), bool)
    for _ in range(level):
        z = np.zeros_like(m)
        m = np.block([[m, m, m], [m, z, m], [m, m, m]])
    return m


def sierpinski_triangle(level):
    # Pascal's triangle mod 2: (i & j) == 0
    i = np.arange(2**level)
    return (i[:, None] & i[None, :]) == 0


@pytest.mark.parametrize(
    "pattern, expected",
    [
        (np.ones((500, 500), bool), 2.0),
        (np.pad(np.ones((1, 900), bool), ((40, 40), (10, 10))), 1.0),
        (np.eye(600, dtype=bool), 1.0),
        (sierpinski_triangle(10), math.log(3) / math.log(2)),
        (sierpinski_carpet(6), math.log(8) / math.log(3)),
    ],
    ids=["square", "line", "diagonal", "sierpinski-triangle", "sierpinski-carpet"],
)
def test_box_counting_dimension(pattern, expected):
    result = box_counting_dimension(pattern)
    assert result.dimension == pytest.approx(expected, abs=0.03)
    assert result.dimension_error < 0.05
    assert result.box_sizes.min() >= 2 and result.box_sizes.max() <= max(pattern.shape) / 4
    assert np.all(np.diff(result.counts) <= 0)


def test_box_counting_bad_input():
    with pytest.raises(ValueError, match="empty"):
        box_counting_dimension(np.zeros((10, 10), bool))
    with pytest.raises(TypeError, match="boolean"):
        box_counting_dimension(np.ones((10, 10)))
    with pytest.raises(ValueError, match="max_size"):
        box_counting_dimension(np.ones((6, 6), bool))


def comb(n_fingers, rows=90, cols=120, base=20, finger_len=(60, 80, 70, 75, 65)):
    """Channel: a base strip at the inlet with n fingers of different lengths."""
    m = np.zeros((rows, cols), bool)
    m[:, :base] = True
    for k in range(n_fingers):
        r0 = 5 + k * (rows - 10) // n_fingers
        m[r0: r0 + 4, base: base + finger_len[k % len(finger_len)]] = True
    return m


def test_channel_tip_length_and_finger_count():
    m = comb(5)
    m[40:44, 110:115] = True  # isolated pocket not connected to the inlet: ignored
    x = (np.arange(m.shape[1]) + 0.5) * 0.7e-3
    y = (np.arange(m.shape[0]) + 0.5) * 0.7e-3
    tip = channel_tip(m, x, y)
    # longest finger (80 px) is the second one
    assert tip.col == 20 + 80 - 1
    assert 5 + 1 * 80 // 5 <= tip.row < 5 + 80 // 5 + 4
    assert tip.x == pytest.approx(x[tip.col]) and tip.y == pytest.approx(y[tip.row])
    assert channel_length(m, 0.7e-3) == pytest.approx(100 * 0.7e-3)
    assert not inlet_connected_channel(m)[41, 112]
    # fingers end at cols 79, 99, 89, 94, 84: 30 px behind the tip (col 69) all five
    # cross the line, 12 px behind (col 87) three of them
    assert finger_count(m, behind=30) == 5
    assert finger_count(m, behind=12) == 3
    assert finger_count(m, behind=0) == 1
    assert finger_count(m, behind=21e-3, pixel_size=0.7e-3) == 5  # 30 px in metres
    assert finger_count(m, behind=200) == 0  # line behind the inlet


def test_no_channel():
    m = np.zeros((10, 10), bool)
    m[3:5, 4:8] = True  # not connected to the inlet
    assert channel_tip(m).col == -1 and np.isnan(channel_tip(m).x)
    assert channel_length(m) == 0.0 and finger_count(m) == 0


def test_patterns_from_dataset_on_grid_masks():
    import xarray as xr

    from trackers.patterns import patterns_from_dataset

    h = 2e-3
    x = (np.arange(150) + 0.5) * h
    y = (np.arange(90) + 0.5) * h
    image = comb(5, rows=90, cols=150)  # [y, x]
    carpet = np.zeros((90, 150), bool)
    carpet[:81, :81] = sierpinski_carpet(4)
    masks = np.stack([image.T, np.zeros((150, 90), bool), carpet.T]).astype(np.int8)
    ds = xr.Dataset({"channel_mask": (("time", "x", "y"), masks)},
                    coords={"time": [1e-3, 2e-3, 3e-3], "x": x, "y": y})
    out = patterns_from_dataset(ds, behind=30 * h)
    assert out["tip_x"][0] == pytest.approx(x[99])
    assert out["channel_length"][0] == pytest.approx(100 * h)
    assert out["finger_count"][0] == 5
    assert np.isnan(out["tip_x"][1]) and out["channel_length"][1] == 0
    assert np.isnan(out["fractal_dimension"][1])
    assert out["fractal_dimension"][2] == pytest.approx(math.log(8) / math.log(3), abs=0.05)
    assert out["finger_count"].attrs["units"] == "1"
    # the fit range: 2 cells up to a quarter of the 81-cell carpet, in metres
    assert out["box_size_min"][2] == pytest.approx(2 * h)
    assert out["box_size_max"][2] == pytest.approx(20 * h)
    assert out["box_size_max"].attrs["units"] == "m"


def test_tip_jumps_find_the_stick_slip_events_of_a_staircase():
    from trackers.patterns import tip_jumps

    # a creeping tip (0.2 mm/ms) with three sudden events: 4 mm over frames 40-42,
    # 6 mm in one frame after frame 90, 3.5 mm over frames 150-153
    rng = np.random.default_rng(5)
    n = 200
    t = np.arange(1, n + 1) * 1e-3
    step = np.full(n, 2e-4)
    step[41:43] += 2e-3
    step[91] += 6e-3
    step[151:154] += 3.5e-3 / 3
    tip = 0.3 + np.cumsum(step)
    tip += rng.normal(0, 5e-5, n)  # segmentation flicker, below the creep
    events = tip_jumps(tip, t)
    # each event is the frame before one of its own steps (steps k -> k+1)
    first, second, third = sorted(events.tolist())
    assert first in (40, 41) and second == 90 and third in (150, 151, 152)
    assert events[0] == 90  # the largest first
    # only the compacted stage: from 100 ms on
    assert tip_jumps(tip, t, start_time=0.1).tolist() == [third]
    # a steady tip has no event; a stage shorter than an event has none either
    assert tip_jumps(0.3 + np.cumsum(np.full(n, 2e-4)), t).size == 0
    assert tip_jumps(tip[:4], t[:4]).size == 0
    with pytest.raises(ValueError, match="duration"):
        tip_jumps(tip, t, duration=0)
