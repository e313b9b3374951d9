"""Segmentation of realistic virtual films against the forward model's true channel.

The films come from the virtual experiment filmed by ``Camera().scaled(level)``:
level 0 has black tracers as dark as the channel and nothing else, level 1 is the
default camera (black tracers, 5 % stuck beads, vignetting and gradient, 2 % flicker
and drift, about 1.5 % shot and read noise, 0.7 px blur, 8 bits). The floors below
are the measured scores less a margin (see README, "Channel segmentation"), so a
regression of the artefact handling fails here.
"""

import numpy as np
import pytest

from pde_granular.virtual.camera import Camera
from pde_granular.virtual.experiment import run_virtual_experiment
from trackers.segmentation import segment_channel, segment_channels

PLAIN = dict(normalise=False, tracers=False, hole_size=0, min_size=0, edge_threshold=None)


def iou(a, b):
    union = np.count_nonzero(a | b)
    return 1.0 if union == 0 else np.count_nonzero(a & b) / union


def scores(masks, truth):
    values = [iou(m, t) for m, t in zip(masks, truth) if t.any()]
    return np.mean(values), np.min(values)


def film(tmp_path, level, seed):
    ex = run_virtual_experiment(
        tmp_path / f"{level}_{seed}", p_in=200e3, n_frames=25, length=0.2, width=0.1,
        spacing=5e-3, pixel_size=1e-3,
        camera=Camera().scaled(level), seed=seed, keep_frames=True, write_frames=False,
        progress=False,
        # the forward model's former defaults, on which the floors below were measured:
        # a channel that fills much of this short cell within 25 frames
        mobility=1e-6, fluidisation_time=0.01, open_fraction=0.2)
    return ex.frames, ex.channel_masks_image


# (level, seed): floors of the mean and the worst frame's IoU of segment_channels
FLOORS = {(0.0, 0): (0.95, 0.90), (0.0, 1): (0.95, 0.90), (0.0, 2): (0.94, 0.88),
          (0.5, 0): (0.92, 0.87), (0.5, 1): (0.92, 0.87),
          (1.0, 0): (0.85, 0.78), (1.0, 1): (0.82, 0.78)}


@pytest.mark.parametrize("level, seed", list(FLOORS))
def test_film_segmentation_against_the_true_channel(tmp_path, level, seed):
    frames, truth = film(tmp_path, level, seed)
    masks = segment_channels(frames)
    assert masks.shape == truth.shape and masks.dtype == np.bool_
    assert not masks[0].any()  # frame 0 is the reference
    mean, worst = scores(masks, truth)
    floor_mean, floor_worst = FLOORS[level, seed]
    assert mean >= floor_mean and worst >= floor_worst, (mean, worst)
    # the bare 30 % rule fails where tracers are as dark as the channel
    plain_mean, _ = scores([segment_channel(f, np.maximum(frames[0], 1), **PLAIN) for f in frames],
                           truth)
    assert plain_mean < mean - 0.15


def test_each_artefact_handling_is_needed(tmp_path):
    frames, truth = film(tmp_path, 1.0, 0)
    full, _ = scores(segment_channels(frames), truth)
    for option in ({"normalise": False}, {"hole_size": 0},
                   {"inlet_connected": False, "min_size": 0}):
        without, _ = scores(segment_channels(frames, **option), truth)
        assert without < full, option


def test_segment_channels_options_are_checked():
    frames = np.full((3, 8, 8), 100, np.uint8)
    assert not segment_channels(frames).any()
    with pytest.raises(ValueError, match="window"):
        segment_channels(frames, window=2)
    with pytest.raises(ValueError, match="refill_frames"):
        segment_channels(frames, refill_frames=0)
    with pytest.raises(ValueError, match="n_frames"):
        segment_channels(frames, n_frames=4)
    with pytest.raises(ValueError, match="3-D"):
        segment_channels(frames[0])
