"""What the film-aware segmentation gets wrong, per artefact level: where its errors lie.

Films of 0.2 x 0.1 m at 1 mm/px, 25 frames (those of the earlier segmentation tests),
filmed by ``Camera().scaled(level)``, seeds 0-2. Every pixel that ``segment_channels``
gets wrong against the forward model's channel is put in one class, by what frame 0
and the current frame show there:

* missed, bright now: brighter than half the local white level although channel
  (beads stuck to the glass);
* missed, tracer of frame 0: dark in frame 0 (below half the local white level) and
  dark now, so its ratio says nothing;
* missed, edge: on the true channel's edge (blur), neither of the above;
* false, beside: false channel touching the true channel (tracers moved next to it);
* false, further: false channel further away.

Each class is given as a percentage of the true channel's area summed over the frames.

    python benchmarks/segmentation_errors.py           # about 2 min on 2 shared cores
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
from scipy import ndimage

from pde_granular.virtual.camera import Camera
from pde_granular.virtual.experiment import run_virtual_experiment
from trackers.segmentation import segment_channels

CLASSES = ("missed, bright now", "missed, tracer of frame 0", "missed, edge", "missed, other",
           "false, beside", "false, further")


def white_level(frame0: np.ndarray) -> np.ndarray:
    """The white packing's level around each pixel of frame 0: frame 0 smoothed over
    its pixels brighter than 80 % of their surroundings."""
    ref = frame0.astype(float)
    light = ndimage.gaussian_filter(ref, 10.0, mode="nearest")
    weight = (ref >= 0.8 * light).astype(float)
    num = ndimage.gaussian_filter(ref * weight, 10.0, mode="nearest")
    return num / np.maximum(ndimage.gaussian_filter(weight, 10.0, mode="nearest"), 1e-12)


def classify(frames: np.ndarray, truth: np.ndarray, masks: np.ndarray) -> np.ndarray:
    """Pixels of each class [px, summed over frames] and the true area [px]."""
    light = white_level(frames[0])
    tracer0 = frames[0] < 0.5 * light
    counts = np.zeros(len(CLASSES) + 1)
    for frame, true, found in zip(frames, truth, masks):
        if not true.any():
            continue
        missed, false = true & ~found, found & ~true
        bright = frame > 0.5 * light
        edge = true & ~ndimage.binary_erosion(true, border_value=1)
        tracer = missed & tracer0 & ~bright
        on_edge = missed & edge & ~bright & ~tracer0
        beside = false & ndimage.binary_dilation(true)
        counts[:-1] += [np.count_nonzero(c) for c in (
            missed & bright, tracer, on_edge, missed & ~bright & ~tracer0 & ~edge,
            beside, false & ~beside)]
        counts[-1] += np.count_nonzero(true)
    return counts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--levels", type=float, nargs="+", default=[0.0, 0.5, 1.0, 1.5, 2.0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    args = parser.parse_args()
    print("| level | " + " | ".join(CLASSES) + " |")
    print("|---" * (len(CLASSES) + 1) + "|")
    with tempfile.TemporaryDirectory() as tmp:
        for level in args.levels:
            total = np.zeros(len(CLASSES) + 1)
            for seed in args.seeds:
                ex = run_virtual_experiment(
                    Path(tmp) / f"{level}_{seed}", p_in=200e3, n_frames=25, length=0.2,
                    width=0.1, spacing=5e-3, pixel_size=1e-3, camera=Camera().scaled(level),
                    seed=seed, keep_frames=True, write_frames=False, progress=False)
                masks = segment_channels(ex.frames)
                total += classify(ex.frames, ex.channel_masks_image, masks)
            shares = 100 * total[:-1] / total[-1]
            print(f"| {level:g} | " + " | ".join(f"{s:.2f} %" for s in shares) + " |", flush=True)


if __name__ == "__main__":
    main()
