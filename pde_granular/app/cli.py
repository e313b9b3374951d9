"""Command line: ``pde-granular run [SCENE] --output DIR``."""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

__all__ = ["main"]


def _build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="pde-granular",
        description="Pore pressure, deformation and compaction of granular packings under air injection.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run a scene (the embedded default when SCENE is omitted)")
    run.add_argument("scene", nargs="?", default=None, help="scene file (TOML)")
    run.add_argument("--output", "-o", default="results", help="output directory (default: results)")
    run.add_argument("--frames", type=int, default=None, help="override the scene's number of frames")
    run.add_argument("--solver", default=None, help="override the scene's solver name")
    run.add_argument("--no-progress", action="store_true", help="hide progress bars")
    run.add_argument("--overwrite", action="store_true",
                     help="replace a run already in the output directory (its files are "
                          "removed first); without it such a directory is refused")
    run.add_argument("--scheduler", default=None,
                     help="run the DIC on Dask: 'local' (a LocalCluster) or a scheduler "
                          "address such as tcp://host:8786 (needs the 'distributed' extra)")
    run.add_argument("--resume", metavar="DIR", default=None,
                     help="continue the interrupted run in DIR from its last committed frame "
                          "(runs without per-frame checkpoints start over, reusing a finished "
                          "virtual experiment and DIC job; the scene is read from "
                          "DIR/manifest.json)")
    study = sub.add_parser("study", help="run a study (several runs) and combine them into "
                                         "study.nc, figures and study.md")
    study.add_argument("study", help="study file (TOML, see pde_granular.app.study)")
    study.add_argument("--output", "-o", required=True, help="study directory")
    study.add_argument("--scheduler", default=None,
                       help="run the members on Dask: 'local' or a scheduler address")
    study.add_argument("--no-progress", action="store_true", help="hide progress bars")
    movie = sub.add_parser("movie", help="write DIR/movie.mp4: pressure and channel, DIC speed "
                                         "and compacted zone side by side")
    movie.add_argument("run", help="run directory")
    movie.add_argument("--fps", type=float, default=10.0, help="frames per second (default 10)")
    show = sub.add_parser("scene", help="print the embedded default scene")
    show.add_argument("--path", action="store_true", help="print its path instead")
    return parser


def _terminate(signum, frame):
    # like Ctrl-C: the run marks itself failed (resumable) on the way out
    raise KeyboardInterrupt("stopped by SIGTERM")


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``pde-granular`` console script."""
    args = _build_parser().parse_args(argv)
    from .scenes import SceneError, default_scene_path, load_scene, scene_from_tables

    if args.command == "scene":
        path = default_scene_path()
        print(path if args.path else path.read_text())
        return 0

    from ..io.checkpoint import ResumeError, read_manifest

    if args.command == "study":
        return _study(args)
    if args.command == "movie":
        from .movie import write_movie

        try:
            print(f"wrote {write_movie(args.run, fps=args.fps, progress=True)}")
        except (FileNotFoundError, OSError) as err:
            print(f"pde-granular: {err}", file=sys.stderr)
            return 2
        return 0
    overrides = {}
    if args.frames is not None:
        overrides["time__n_frames"] = args.frames
    if args.solver is not None:
        overrides["solver__name"] = args.solver
    if args.scheduler is not None:
        overrides["analyses__scheduler"] = args.scheduler
    output = Path(args.output)
    try:
        if args.resume is not None:
            output = Path(args.resume)
            if args.scene is not None or overrides:
                raise SceneError("--resume continues the stored scene of the run; give no "
                                 "SCENE, --frames or --solver with it")
            scene = scene_from_tables(read_manifest(output)["scene"], output / "manifest.json")
        else:
            scene = load_scene(args.scene, **overrides)
    except (SceneError, ResumeError) as err:
        print(f"pde-granular: {err}", file=sys.stderr)
        return 2
    from .pipeline import run_scene
    from .stages.simulate import SolverError

    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        result = run_scene(scene, output, progress=not args.no_progress,
                           resume=args.resume is not None, overwrite=args.overwrite)
    except (SceneError, ResumeError) as err:
        print(f"pde-granular: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as err:
        reason = err.args[0] if err.args else "interrupted"
        print(f"pde-granular: {reason}; the run in {output} is marked failed and its "
              f"committed frames are kept: continue with `pde-granular run --resume {output}`",
              file=sys.stderr)
        return 130
    except (OSError, SolverError) as err:
        # faults of the machine or the numerics: the manifest says failed, the message
        # says why; a full traceback adds nothing a user can act on
        print(f"pde-granular: {err}", file=sys.stderr)
        return 1
    finally:
        signal.signal(signal.SIGTERM, previous)
    if result.results is not None:
        print(f"wrote {result.results}")
    for fig in result.figures:
        print(f"wrote {fig}")
    print(f"wrote {result.summary}")
    return 0


def _study(args) -> int:
    from .study import StudyError, run_study

    try:
        result = run_study(args.study, args.output, scheduler=args.scheduler,
                           progress=not args.no_progress)
    except (StudyError, OSError, ValueError) as err:
        print(f"pde-granular: {err}", file=sys.stderr)
        return 2
    failed = {name: r for name, r in result.items() if r["status"] != "complete"}
    for name, r in failed.items():
        print(f"pde-granular: run {name} failed: {r.get('error')}", file=sys.stderr)
    reused = sum(1 for r in result.values() if r.get("reused"))
    print(f"{len(result) - len(failed)} of {len(result)} runs complete ({reused} reused)")
    for path in [result.study, *result.figures.values(), result.summary]:
        print(f"wrote {path}")
    return 1 if failed else 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
