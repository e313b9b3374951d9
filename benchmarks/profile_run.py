"""Where the time of a run goes: rendering, pressure, DIC, strain, compaction, writing.

Runs a scene once with timers around the functions that do each part of the work
and prints a table of the wall time spent in each, exclusive of the parts nested in
it (the NetCDF writes of the compaction tracker count as writing, not compaction).
A truncated paper-scale run (``--frames 60``) estimates the full one: the per-frame
parts scale with the number of frames, the rest (start-up, figures, the checks at
the end) is reported apart.

Usage::

    python benchmarks/profile_run.py                     # the default scene
    python benchmarks/profile_run.py examples/scenes/paper_scale.toml --frames 60

The scene's ``time.n_frames`` is overridden with ``--frames``; ``--output`` keeps the
run folder (default: a temporary one).
"""

from __future__ import annotations

import argparse
import functools
import importlib
import tempfile
import time
from collections import defaultdict
from pathlib import Path

#: (module, attribute path, part): the functions timed, and the part each counts to
TIMED = [
    ("pde_granular.app.pipeline", "open_film", "forward model (growth, flow, truth pressure)"),
    ("pde_granular.virtual.camera", "Exposure.frame", "rendering"),
    ("pde_granular.virtual.render", "write_tiff", "writing: film (TIFF)"),
    ("pde_granular.virtual.experiment", "write_tiff", "writing: film (TIFF)"),
    ("pde_granular.app.pipeline", "channel_masks", "segmentation"),
    ("pde_granular.app.stages.simulate", "solve_pressure", "pressure (PDE and other trackers)"),
    ("trackers.dic_tracker", "DICSequence.advance", "DIC"),
    ("trackers.dic_tracker", "StrainTracker.compute", "strain"),
    ("trackers.analysis_trackers", "CompactionTracker.handle", "compaction"),
    ("pde_granular.io.netcdf", "FrameWriter.append", "writing: NetCDF"),
    ("pde_granular.io.netcdf", "FrameWriter.write_series", "writing: NetCDF"),
    ("pde_granular.io.netcdf", "FrameWriter.write_static", "writing: NetCDF"),
    ("pde_granular.io.checkpoint", "commit_frame", "writing: checkpoint"),
    ("pde_granular.app.pipeline", "draw_figures", "figures"),
    ("pde_granular.app.stages.accuracy", "pressure_error_estimate", "checks at the end"),
    ("pde_granular.app.compare", "compare_with_truth", "checks at the end"),
]
#: parts done once per frame (they scale with the number of frames)
PER_FRAME = {"forward model (growth, flow, truth pressure)", "rendering",
             "writing: film (TIFF)", "segmentation", "pressure (PDE and other trackers)",
             "DIC", "strain", "compaction", "writing: NetCDF", "writing: checkpoint"}


class PartTimer:
    """Wall time per part, exclusive of the timed parts nested inside it."""

    def __init__(self, timed=None):
        #: (module, function or Class.method, part) of every function to time
        self.timed = TIMED if timed is None else timed
        self.seconds: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        self._stack: list[list] = []  # [part, start, time of nested parts]

    def add(self, part: str, seconds: float) -> None:
        """Count ``seconds`` of exclusive time to ``part``."""
        self.seconds[part] += seconds

    def wrap(self, func, part: str):
        @functools.wraps(func)
        def timed(*args, **kwargs):
            self._stack.append([part, time.perf_counter(), 0.0])
            try:
                return func(*args, **kwargs)
            finally:
                name, start, nested = self._stack.pop()
                total = time.perf_counter() - start
                self.add(name, total - nested)
                self.calls[name] += 1
                if self._stack:
                    self._stack[-1][2] += total
        return timed

    def install(self) -> None:
        seen = set()
        for module_name, path, part in self.timed:
            module = importlib.import_module(module_name)
            owner, _, attr = path.rpartition(".")
            target = getattr(module, owner) if owner else module
            if not hasattr(target, attr) or (id(target), attr) in seen:
                continue
            seen.add((id(target), attr))
            setattr(target, attr, self.wrap(getattr(target, attr), part))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("scene", nargs="?", default=None, help="scene file (default scene if omitted)")
    parser.add_argument("--frames", type=int, default=None, help="override time.n_frames")
    parser.add_argument("--output", type=Path, default=None, help="keep the run in this folder")
    args = parser.parse_args(argv)

    from pde_granular.app.pipeline import run_scene
    from pde_granular.app.scenes import load_scene

    overrides = {} if args.frames is None else {"time__n_frames": args.frames}
    scene = load_scene(args.scene, **overrides)
    timer = PartTimer()
    timer.install()
    with tempfile.TemporaryDirectory() as tmp:
        out = args.output or Path(tmp) / "run"
        t0 = time.perf_counter()
        run_scene(scene, out, progress=False)
        wall = time.perf_counter() - t0
        size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
        film = sum(p.stat().st_size for p in out.rglob("frame_*.tif"))
    n = scene.time.n_frames
    timed = sum(timer.seconds.values())
    print(f"scene {scene.name!r}, {n} frames: wall {wall:.1f} s, "
          f"output {size / 1e6:.1f} MB ({film / 1e6:.1f} MB of it the film)\n")
    print("| part | s | % of wall | per frame |")
    print("|---|---|---|---|")
    rows = sorted(timer.seconds.items(), key=lambda kv: -kv[1])
    rows.append(("other (start-up, stages' own work, summary)", wall - timed))
    for part, seconds in rows:
        per = f"{seconds / n * 1e3:.0f} ms" if part in PER_FRAME else "once"
        print(f"| {part} | {seconds:.1f} | {100 * seconds / wall:.0f} % | {per} |")


if __name__ == "__main__":
    main()
