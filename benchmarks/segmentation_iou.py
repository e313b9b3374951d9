"""Channel segmentation on realistic virtual films: IoU against the truth per artefact level.

Every film is the default scene's virtual experiment (200 kPa, 0.70 x 0.32 m packing,
1 mm/px, 5 mm grid, 150 frames) filmed by ``Camera().scaled(level)``: level 0 has
black tracers but no other artefact, level 1 is the default camera (the default
scene's), level 2 doubles every artefact. For each film the paper's bare rule, the
single-frame ``segment_channel`` and the film-aware ``segment_channels`` are scored
by the intersection over union with the true channel of every frame that has one.

    python benchmarks/segmentation_iou.py                 # 5-10 min per film on 2 shared cores
    python benchmarks/segmentation_iou.py --levels 1 --seeds 0

It adds each film's row to ``benchmarks/results/segmentation_iou.json`` as soon as it
is measured (a row of the same level and seed is replaced, so runs of a few levels
each build one table) and prints a Markdown table of the rows of this run.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from pde_granular.virtual.camera import Camera
from pde_granular.virtual.experiment import run_virtual_experiment
from trackers.segmentation import PAPER_RULE, segment_channel, segment_channels

PLAIN = PAPER_RULE


def iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.count_nonzero(a | b)
    return 1.0 if union == 0 else np.count_nonzero(a & b) / union


def score(masks, truth) -> tuple[float, float]:
    values = [iou(m, t) for m, t in zip(masks, truth) if t.any()]
    return float(np.mean(values)), float(np.min(values))


def film(level: float, seed: int, n_frames: int, folder: Path):
    ex = run_virtual_experiment(folder, p_in=200e3, n_frames=n_frames, spacing=5e-3,
                                pixel_size=1e-3, camera=Camera().scaled(level), seed=seed,
                                keep_frames=True, write_frames=False, progress=False)
    return ex.frames, ex.channel_masks_image


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--levels", type=float, nargs="+", default=[0.0, 0.5, 1.0, 1.5, 2.0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--frames", type=int, default=150)
    args = parser.parse_args()
    out = Path(__file__).parent / "results" / "segmentation_iou.json"
    out.parent.mkdir(exist_ok=True)
    stored = json.loads(out.read_text()) if out.is_file() else []
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for level in args.levels:
            for seed in args.seeds:
                frames, truth = film(level, seed, args.frames, Path(tmp) / f"{level}_{seed}")
                first = np.maximum(frames[0], 1)  # the bare rule needs frame 0 > 0
                plain = score([segment_channel(f, first, **PLAIN) for f in frames], truth)
                single = score([segment_channel(f, frames[0]) for f in frames], truth)
                t0 = time.perf_counter()
                whole = score(segment_channels(frames), truth)
                seconds = time.perf_counter() - t0
                row = dict(level=level, seed=seed, paper_rule=plain, segment_channel=single,
                           segment_channels=whole, film_seconds=seconds)
                rows.append(row)
                print(json.dumps(row), flush=True)
                stored = [r for r in stored if (r["level"], r["seed"]) != (level, seed)] + [row]
                stored.sort(key=lambda r: (r["level"], r["seed"]))
                out.write_text(json.dumps(stored, indent=1))
    print("\n| level | seed | paper's rule mean / min | segment_channel mean / min "
          "| segment_channels mean / min |\n|---|---|---|---|---|")
    for r in rows:
        print("| {level:g} | {seed} | {a[0]:.3f} / {a[1]:.3f} | {b[0]:.3f} / {b[1]:.3f} "
              "| {c[0]:.3f} / {c[1]:.3f} |".format(a=r["paper_rule"], b=r["segment_channel"],
                                                  c=r["segment_channels"], **r))
    # the goal: mean >= 0.95 and worst frame >= 0.90 on every film of a level
    print("\n| level | segment_channels: lowest mean | lowest worst frame | goal met |\n|---|---|---|---|")
    for level in args.levels:
        films = [r["segment_channels"] for r in rows if r["level"] == level]
        low_mean, low_worst = min(m for m, _ in films), min(w for _, w in films)
        met = "yes" if low_mean >= 0.95 and low_worst >= 0.90 else "no"
        print(f"| {level:g} | {low_mean:.3f} | {low_worst:.3f} | {met} |")


if __name__ == "__main__":
    main()
