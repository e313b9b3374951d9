"""Channel segmentation by the brightness ratio to the first frame."""

import numpy as np
import pytest

from trackers.segmentation import PAPER_RULE, channel_area, segment_channel

# the paper's bare per-pixel rule, every artefact handling switched off
PLAIN = PAPER_RULE


@pytest.fixture
def frames():
    rng = np.random.default_rng(0)
    initial = rng.uniform(100, 200, (60, 80)).astype(np.uint8)
    frame = initial.copy()
    frame[20:30, 0:50] = (initial[20:30, 0:50] * 0.2).astype(np.uint8)  # channel from the inlet
    frame[45:47, 60:62] = 0  # an isolated 4-px speck
    return frame, initial


def test_threshold_rule_per_pixel(frames):
    frame, initial = frames
    mask = segment_channel(frame, initial, 0.3, **PLAIN)
    expected = frame.astype(float) < 0.3 * initial.astype(float)
    np.testing.assert_array_equal(mask, expected)
    assert mask[20:30, 0:50].all() and mask[45:47, 60:62].all()
    assert mask.sum() == 500 + 4


def test_cleanup(frames):
    frame, initial = frames
    assert segment_channel(frame, initial, **dict(PLAIN, min_size=5)).sum() == 500
    # the default removes specks of a bead's size (the 4-px one is a moved tracer)
    assert segment_channel(frame, initial).sum() == 500
    only_inlet = segment_channel(frame, initial, **dict(PLAIN, inlet_connected=True))
    assert only_inlet.sum() == 500 and not only_inlet[45:47, 60:62].any()


def test_channel_area(frames):
    mask = segment_channel(*frames, min_size=5)
    assert channel_area(mask, 0.7e-3) == pytest.approx(500 * 0.49e-6)
    with pytest.raises(TypeError, match="boolean"):
        channel_area(mask.astype(int), 0.7e-3)
    with pytest.raises(ValueError, match="pixel_size"):
        channel_area(mask, 0.0)


def test_bad_input(frames):
    frame, initial = frames
    with pytest.raises(ValueError, match="same shape"):
        segment_channel(frame[:10], initial)
    with pytest.raises(TypeError, match="same dtype"):
        segment_channel(frame.astype(float), initial)
    bad = initial.astype(float)
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        segment_channel(frame.astype(float), bad)
    dark = initial.copy()
    dark[5, 5] = 0
    with pytest.raises(ValueError, match="<= 0"):
        segment_channel(frame, dark, tracers=False)
    segment_channel(frame, dark)  # by default a black pixel of frame 0 is a tracer
    with pytest.raises(ValueError, match="threshold"):
        segment_channel(frame, initial, 1.5)
    with pytest.raises(ValueError, match="min_size"):
        segment_channel(frame, initial, min_size=-1)


def tracer_scene():
    """A packing at 200 with black tracers (4 x 4 px at 20) in frame 0, and a frame in
    which a channel at the grey level 20 (light through the empty gap, not black)
    runs from the inlet over some of the tracers; the tracers beside it stay."""
    rng = np.random.default_rng(3)
    initial = np.full((60, 90), 200.0)
    tracers = [(r, c) for r in range(2, 56, 9) for c in range(3, 86, 11)]
    for r, c in tracers:
        initial[r:r + 4, c:c + 4] = 20.0
    truth = np.zeros(initial.shape, bool)
    truth[18:36, :60] = True
    frame = np.where(truth, 20.0, initial)
    noise = 2.0
    return (initial + noise * rng.standard_normal(initial.shape),
            frame + noise * rng.standard_normal(frame.shape), truth)


def test_black_tracers_under_a_grey_channel():
    initial, frame, truth = tracer_scene()
    # the bare rule: the tracers under the channel stay packing (their ratio is 1)
    plain = segment_channel(frame, initial, **PLAIN)
    under = truth & (initial < 100)
    assert under.sum() > 100 and not plain[under].any()
    # the defaults: the channel's grey level is measured, the tracers under it take
    # the side of their informative neighbours, those beside it stay packing
    mask = segment_channel(frame, initial)
    np.testing.assert_array_equal(mask, truth)


def test_a_tracer_at_the_channel_edge_is_shared_along_the_edge():
    initial, frame, truth = tracer_scene()
    # the channel's edges run through the middle of the tracers of rows 20-23 and
    # 38-41: twelve tracers crossed, half of each under the channel
    truth = np.zeros(initial.shape, bool)
    truth[22:40, :60] = True
    frame = np.where(truth, 20.0, initial)
    mask = segment_channel(frame, initial)
    crossed = np.zeros(initial.shape, bool)
    crossed[20:24, :62] = crossed[38:42, :62] = True
    crossed &= initial < 100
    assert crossed.sum() == 12 * 16
    wrong = mask != truth
    assert np.count_nonzero(wrong[crossed]) <= 12  # at most a pixel per crossed tracer
    assert np.count_nonzero(wrong) == np.count_nonzero(wrong[crossed])


def test_a_stuck_bead_across_a_strip_along_the_inlet():
    from trackers.segmentation import segment_channels

    # a packing that opens a two-pixel strip along the inlet face from frame 2 on; a
    # bead stuck to the glass spans the strip over rows 10-12 (3 px, bright in the
    # channel), while rows 30-37 (8 px, longer than a bead spot) stay packing
    initial = np.full((60, 40), 200, np.uint8)
    truth = np.zeros(initial.shape, bool)
    truth[:, :2] = True
    truth[30:38, :2] = False
    frame = np.where(truth, 20, initial).astype(np.uint8)
    frame[10:13, :2] = 200
    film = np.stack([initial, initial, frame, frame, frame, frame])
    masks = segment_channels(film)
    # the stuck bead leaves the inlet column open, though it opens onto the packing
    # behind the strip; the packing held against the inlet stays packing
    assert masks[-1][:, 0].sum() == 60 - 8
    strip = truth[:, 1].copy()
    strip[10:13] = False
    np.testing.assert_array_equal(masks[-1][:, 1], strip)
    assert not masks[-1][:, 2:].any()
    # without the inlet's handling the bead's pixels are packing
    plain = segment_channels(film, inlet_connected=False)
    assert not plain[-1][10:13, 0].any()


def creeping_tracer_film(n=24, rows=40, cols=60):
    """A channel along the inlet (columns 0-9, open from frame 1), a finger that
    opens abruptly in frame 8 (rows 5-8, columns 10-17), and a black tracer (a
    Gaussian spot of radius 1.5 px, as dark as the channel) pushed towards the
    channel by 1/4 px a frame from column 17 until it touches it at column 12."""
    white, dark = 200.0, 10.0
    yy, xx = np.mgrid[:rows, :cols]
    frames, truth = [], []
    for k in range(n):
        t = np.zeros((rows, cols), bool)
        if k >= 1:
            t[:, :10] = True
        if k >= 8:
            t[5:9, 10:18] = True
        x = max(17.0 - 0.25 * k, 12.0)
        spot = np.exp(-((xx - x) ** 2 + (yy - 25.0) ** 2) / (2 * 1.5**2))
        image = white - (white - dark) * np.minimum(1.3 * spot, 1.0)
        frames.append(np.where(t, dark, image).round().astype(np.uint8))
        truth.append(t)
    return np.stack(frames), np.stack(truth)


def test_a_tracer_pushed_onto_the_channel_is_no_channel():
    from trackers.segmentation import segment_channels

    frames, truth = creeping_tracer_film()
    spot = frames[-1] < 105  # the tracer's dark pixels in the last frame
    spot[:, :10] = spot[:15] = False
    assert spot.sum() >= 9 and not truth[-1][spot].any()
    # frame 0 says channel where the tracer now is: without the onset judgement the
    # tracer joins the channel it touches (measured: 12 of its 13 dark pixels)
    plain = segment_channels(frames, onset=False)
    assert plain[-1][spot].sum() >= 0.9 * spot.sum()
    # with it the pixels that were dark before they turned take the side of their
    # nearest neighbour that tells; the tracer's core, which fell from a quarter of
    # the white to the channel's level in the last two frames, still tells channel
    # (measured: 7 of 13)
    masks = segment_channels(frames)
    assert masks[-1][spot].sum() <= 0.6 * spot.sum()
    # the finger that opened at once is kept whole, and nothing else is wrong
    for mask, true in zip(masks, truth):
        np.testing.assert_array_equal(mask[~spot], true[~spot])
    np.testing.assert_array_equal(masks[8:20], truth[8:20])
