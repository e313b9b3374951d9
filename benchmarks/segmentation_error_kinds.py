"""Where the error of ``segment_channels`` lies on the default scene's film, by kind.

The film is that of ``benchmarks/segmentation_iou.py`` (the default scene, 150 frames,
``Camera().scaled(level)``). Each wrong pixel of every frame with a channel is put in
the kinds below by what frame 0 and the current frame show there (the kinds overlap),
and for each kind the IoU (mean / worst frame) is given as if that kind alone were
right: its pixels set to the truth. With and without the onset judgement.

    python benchmarks/segmentation_error_kinds.py --level 1 --seed 0   # about 2 min
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
from scipy import ndimage

from segmentation_iou import film, iou
from trackers.segmentation import _WHITE_LEVEL, _white_level, segment_channels


def kinds(frames, truth, masks):
    """``{kind: [pixels of each frame with a channel]}`` and those frames."""
    f0 = frames[0].astype(float)
    light = _white_level(f0, f0 <= 0)
    white0 = f0 >= _WHITE_LEVEL * light
    first = np.where(truth.any(axis=0), truth.argmax(axis=0), -1)
    cols = np.arange(truth.shape[2])[None, :]
    ks = [k for k in range(len(truth)) if truth[k].any()]
    out: dict[str, list] = {}
    for k in ks:
        t, s = truth[k], masks[k]
        fp, fn = s & ~t, t & ~s
        ratio = frames[k] / np.maximum(f0, 1)
        # the frame's light level: the median ratio over the white packing
        gain = np.median(ratio[white0 & (ratio > 0.5)])
        now = frames[k] / (gain * light)
        beside = ndimage.binary_dilation(t, np.ones((3, 3), dtype=bool))
        edge = t & ~ndimage.binary_erosion(t)
        for name, pix in (
            ("false, beside the channel (8-neighbour)", fp & beside),
            ("false, further, white in frame 0 (moved tracers)", fp & ~beside & white0),
            ("false, further, dark in frame 0", fp & ~beside & ~white0),
            ("false, where the channel opens only later", fp & (first > k)),
            ("missed, tracer of frame 0 (below 80 % of the white)", fn & ~white0),
            ("missed, bright now (above 50 % of the white)", fn & white0 & (now > 0.5)),
            ("missed, white in frame 0 and dark now", fn & white0 & (now <= 0.5)),
            ("missed, on the true channel's edge", fn & edge),
            ("missed, inside the true channel", fn & ~edge),
            ("errors in the inlet strip (columns 0-2)", (fp | fn) & (cols < 3)),
        ):
            out.setdefault(name, []).append(pix)
    return out, ks


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--level", type=float, default=1.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--frames", type=int, default=150)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        frames, truth = film(args.level, args.seed, args.frames, Path(tmp) / "film")
    for onset in (False, True):
        masks = segment_channels(frames, onset=onset)
        by_kind, ks = kinds(frames, truth, masks)
        scores = [iou(masks[k], truth[k]) for k in ks]
        fp = sum(np.count_nonzero(masks[k] & ~truth[k]) for k in ks)
        fn = sum(np.count_nonzero(truth[k] & ~masks[k]) for k in ks)
        area = sum(np.count_nonzero(truth[k]) for k in ks)
        print(f"\nonset={onset}: IoU {np.mean(scores):.3f} / {np.min(scores):.3f} (worst: frame "
              f"{ks[int(np.argmin(scores))]}; {len(ks)} frames with a channel from frame {ks[0]}); "
              f"{fp} false, {fn} missed of {area} channel pixel-frames")
        print("| kind | pixel-frames | IoU if it were right |\n|---|---|---|")
        for name, pixels in by_kind.items():
            fixed = []
            for k, pix in zip(ks, pixels):
                m = masks[k].copy()
                m[pix] = truth[k][pix]
                fixed.append(iou(m, truth[k]))
            count = sum(int(np.count_nonzero(p)) for p in pixels)
            print(f"| {name} | {count} | {np.mean(fixed):.3f} / {np.min(fixed):.3f} |")


if __name__ == "__main__":
    main()
