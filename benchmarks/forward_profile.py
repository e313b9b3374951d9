"""Where the forward model's time goes, frame by frame, on a scene's parameters.

Calls :func:`pde_granular.virtual.experiment.run_virtual_experiment` directly with the
arguments the film stage gives it for the scene (camera, truth sampling, model keys),
with timers around its parts, and prints the wall time of each part per frame. The
timers wrap functions by name, so the same script times any version of the package
on ``PYTHONPATH`` (a part a version does not have is left out).

Usage::

    python benchmarks/forward_profile.py examples/scenes/paper_scale.toml --frames 25
    python benchmarks/forward_profile.py SCENE --frames 25 --json out.json

``--per-frame`` prints every frame's row; ``--write-frames`` also writes the TIFFs;
``--save run.npz`` keeps the channel masks, pressure and solid fraction for comparing
two versions.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import tempfile
import time
from collections import defaultdict
from pathlib import Path

from profile_run import PartTimer  # the same exclusive-time wrapper, per frame here

#: (module, attribute path, part)
TIMED = [
    ("pde_granular.virtual.truth_pressure", "TruthPressure.advance", "truth pressure"),
    ("pde_granular.virtual.truth_pressure", "TruthPressure.set_channel_mask", "truth pressure"),
    ("pde_granular.virtual.experiment", "blocked_by_jamming", "growth (blocked, open, admissible)"),
    ("pde_granular.virtual.experiment", "open_emptied", "growth (blocked, open, admissible)"),
    ("pde_granular.virtual.experiment", "admissible_growth", "growth (blocked, open, admissible)"),
    ("pde_granular.virtual.growth", "advance_interface", "growth (interface sub-steps)"),
    ("pde_granular.virtual.experiment", "flow_step", "bead flow (flow_step)"),
    ("pde_granular.virtual.granular_flow", "jamming_projection", "jamming projection"),
    ("pde_granular.virtual.granular_flow", "compaction_fluxes", "compaction spreading"),
    ("pde_granular.virtual.granular_flow", "deposit_invaded", "bead flow: deposit"),
    ("pde_granular.virtual.experiment", "extend_into_channel", "tracers and image fields"),
    ("pde_granular.virtual.experiment", "interpolate_field", "tracers and image fields"),
    ("pde_granular.virtual.experiment", "advect_points", "tracers and image fields"),
    ("pde_granular.virtual.experiment", "channel_mask_image", "tracers and image fields"),
    ("pde_granular.virtual.camera", "Exposure.frame", "rendering"),
    ("pde_granular.io.netcdf", "FrameWriter.append", "writing truth.nc"),
    ("pde_granular.virtual.experiment", "write_tiff", "writing TIFF"),
]


class FrameTimer(PartTimer):
    """Wall time per part and per frame, exclusive of the timed parts nested inside."""

    def __init__(self):
        super().__init__(TIMED)
        self.frames: list[dict[str, float]] = []
        self.current: dict[str, float] = defaultdict(float)
        self._frame_start = None

    def add(self, part: str, seconds: float) -> None:
        super().add(part, seconds)
        self.current[part] += seconds

    def frame_done(self) -> None:
        now = time.perf_counter()
        if self._frame_start is not None:
            row = dict(self.current)
            row["total"] = now - self._frame_start
            row["other"] = row["total"] - sum(v for k, v in self.current.items())
            self.frames.append(row)
        self.current = defaultdict(float)
        self._frame_start = now

    def install(self) -> None:
        super().install()
        # a frame ends when its camera image is made (the last step of `record`)
        from pde_granular.virtual import camera

        frame = camera.Exposure.frame

        @functools.wraps(frame)
        def counted(*args, **kwargs):
            out = frame(*args, **kwargs)
            self.frame_done()
            return out
        camera.Exposure.frame = counted


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("scene", nargs="?", default=None)
    parser.add_argument("--frames", type=int, default=25)
    parser.add_argument("--per-frame", action="store_true")
    parser.add_argument("--write-frames", action="store_true")
    parser.add_argument("--json", type=Path, default=None, help="write the per-frame rows here")
    parser.add_argument("--save", type=Path, default=None,
                        help="write the masks, pressure and solid fraction here (.npz)")
    parser.add_argument("--cprofile", type=Path, default=None, help="write cProfile stats here")
    args = parser.parse_args(argv)

    import pde_granular
    from pde_granular.app.pipeline import cell_from_scene
    from pde_granular.app.scenes import load_scene
    from pde_granular.app.stages import film as film_stage
    from pde_granular.virtual import experiment

    scene = load_scene(args.scene, time__n_frames=args.frames)
    cell = cell_from_scene(scene)
    timer = FrameTimer()
    timer.install()
    v, tm = scene.virtual, scene.time
    load = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        kwargs = dict(
            p_in=scene.injection.p_in, n_frames=tm.n_frames, length=cell.length,
            width=cell.width, spacing=cell.spacings[0], pixel_size=cell.pixel_size,
            frame_interval=tm.frame_interval, gap=cell.gap,
            tracer_fraction=v.tracer_fraction, camera=v.make_camera(), seed=v.seed,
            progress=False, write_frames=args.write_frames,
            **film_stage._truth_sampling(scene, cell), **v.model())
        t0 = time.perf_counter()
        if args.cprofile:
            import cProfile

            prof = cProfile.Profile()
            prof.enable()
            exp = experiment.run_virtual_experiment(Path(tmp) / "virtual", **kwargs)
            prof.disable()
            prof.dump_stats(args.cprofile)
        else:
            exp = experiment.run_virtual_experiment(Path(tmp) / "virtual", **kwargs)
        wall = time.perf_counter() - t0
    load_after = os.getloadavg()
    rows = timer.frames  # frames 1 .. n-1
    parts = sorted({k for r in rows for k in r} - {"total", "other"})
    parts.append("other")
    print(f"package {Path(pde_granular.__file__).parent}, scene {scene.name!r}, "
          f"{args.frames} frames, grid {exp.cell.shape}, image {exp.geometry.shape}: "
          f"wall {wall:.1f} s; load average {load[0]:.2f} before, {load_after[0]:.2f} after")
    print(f"final channel cells {int(exp.channel_masks[-1].sum())}")
    if args.per_frame:
        print("frame " + " ".join(f"{p[:12]:>12}" for p in parts) + "        total")
        for k, r in enumerate(rows, start=1):
            print(f"{k:5d} " + " ".join(f"{r.get(p, 0.0):12.3f}" for p in parts)
                  + f" {r['total']:12.3f}")
    n = len(rows)
    halves = [("frames 1-%d" % (n // 2), rows[: n // 2]), ("frames %d-%d" % (n // 2 + 1, n),
                                                            rows[n // 2:])]
    print("\n| part | " + " | ".join(f"s/frame, {h}" for h, _ in halves) + " | s total |")
    print("|---|" + "---|" * (len(halves) + 1))
    for p in parts + ["total"]:
        means = [sum(r.get(p, 0.0) for r in rs) / max(len(rs), 1) for _, rs in halves]
        total = sum(r.get(p, 0.0) for r in rows)
        print(f"| {p} | " + " | ".join(f"{m:.3f}" for m in means) + f" | {total:.1f} |")
    if args.save:
        import numpy as np

        np.savez_compressed(args.save, masks=exp.channel_masks, pressure=exp.pressure,
                            solid_fraction=exp.solid_fraction,
                            tracer_displacement=exp.tracer_displacement)
    if args.json:
        args.json.write_text(json.dumps(dict(
            package=str(Path(pde_granular.__file__).parent), wall=wall, load=load,
            load_after=load_after, rows=rows,
            masks_sum=[int(m.sum()) for m in exp.channel_masks]), indent=1))


if __name__ == "__main__":
    main()
