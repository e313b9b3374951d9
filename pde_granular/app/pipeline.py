"""The main job: run a scene from frames (or masks) to stored fields, figures and a summary.

A run is a short sequence of stages (:mod:`.stages`), each a function with explicit
inputs and outputs: the film → the channel masks, made once on the image and on the
grid and handed to both the PDE and the DIC → the pressure and the DIC, trackers of
one py-pde run → fields derived from the stored files (profiles, rheology, patterns)
→ the report (figures, comparison with a virtual experiment's truth, summary). Only
what the scene needs is built (:func:`~.plan.plan_components`).

Files written into the output directory:

``results.nc``
    pressure fields (dims ``time, x, y``), see :mod:`trackers.storage`.
``dic.nc``, ``strain.nc``
    DIC and strain fields (dims ``time, y, x``), see :mod:`trackers.dic_tracker`.
``analysis.nc``, ``compaction.nc``, ``patterns.nc``
    width-averaged profiles and characteristic depths; compaction zone and front;
    channel tip, length, fingers and fractal dimension.
``rheology.nc``
    Bingham fits per DIC frame, see :func:`trackers.coupling.rheology_dataset`.
``*.png``
    the paper's figures that the stored variables allow (:mod:`pde_granular.app.figures`).
``summary.md``
    what was measured, the pressure error estimated on a grid twice as fine
    (:mod:`.stages.accuracy`), and for a virtual experiment the error of each stage.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..geometry import HeleShawCell
from .plan import check_memory, checkpoint_blockers, frame_files, plan_components
from .scenes import Scene
from .stages.derived import write_patterns, write_profiles, write_rheology
from .stages.dic import DICStage, dic_trackers
from .stages.film import Film, open_film
from .stages.masks import ChannelMasks, channel_masks
from .stages.report import draw_figures
from .summary import write_summary

__all__ = ["RunResult", "checkpoint_blockers", "plan_components", "run_scene"]


@dataclass
class RunResult:
    """Where a run wrote its files and what it measured."""

    output: Path
    results: Path | None
    files: dict[str, Path] = field(default_factory=dict)
    figures: list[Path] = field(default_factory=list)
    summary: Path | None = None
    components: dict[str, bool] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    measurements: dict[str, Any] = field(default_factory=dict)


def cell_from_scene(scene: Scene) -> HeleShawCell:
    """The Hele-Shaw cell and grid of a scene's ``[cell]`` table."""
    c = scene.cell
    return HeleShawCell(length=c.length, width=c.width, spacing=c.spacing, gap=c.gap,
                        pixel_size=c.pixel_size)


def run_scene(scene: Scene, output: str | Path, *, progress: bool = True,
              resume: bool = False, overwrite: bool = False) -> RunResult:
    """Run a validated scene; see the module description for what is written.

    Pressure runs commit every stored frame: ``results.nc`` is flushed, then the
    state is checkpointed (``checkpoint.npz``) and the manifest (``manifest.json``:
    scene, versions, status, last committed frame) is updated, each replaced
    atomically. ``resume=True`` continues such a run from its last committed frame;
    the finished files equal those of an uninterrupted run. With in-loop DIC the
    checkpoint also holds the total displacements and the warm start, ``dic.nc``,
    ``strain.nc`` and ``compaction.nc`` are committed with ``results.nc``, and a
    finished virtual experiment is reopened rather than run again; profiles and fits
    are computed from the files at the end. Runs that are not checkpointed per frame
    (:func:`checkpoint_blockers` says why: DIC-only scenes, distributed DIC, pressure
    advected with the in-loop DIC velocity) and runs stopped before their first
    commit resume by starting over, reusing a finished virtual experiment and the
    committed pairs of a distributed DIC job.

    Parameters
    ----------
    scene : Scene
        From :func:`pde_granular.app.scenes.load_scene`.
    output : path
        Output directory (created).
    progress : bool
        Show progress bars.
    resume : bool
        Continue the interrupted run in ``output`` instead of starting anew.
    overwrite : bool
        Remove the files of a run already in ``output`` first; without it such a
        folder is refused (:func:`pde_granular.io.run_folder.check_new_run`).

    Raises
    ------
    SceneError
        When the run would not fit in memory (before any work).
    ResumeError
        When ``output`` holds another run, or another process is using it.
    """
    from ..io.run_folder import RunLock, check_new_run

    output = Path(output)
    plan = plan_components(scene)
    check_memory(scene, plan)
    with RunLock(output):
        if not resume:
            check_new_run(output, overwrite=overwrite)
        return _run_locked(scene, output, plan, progress, resume)


def _run_locked(scene: Scene, output: Path, plan: dict[str, bool], progress: bool,
                resume: bool) -> RunResult:
    """:func:`run_scene` once the folder's lock is held."""
    from ..io.checkpoint import (
        CHECKPOINT_NAME, check_resumable, finish_run, reopen_writers, resume_point, start_run)

    checkpointed = not checkpoint_blockers(scene, plan)
    point = None
    if resume:
        check_resumable(output, scene.tables)
        if checkpointed and (output / CHECKPOINT_NAME).is_file():
            point = resume_point(output, scene=scene.tables)
        else:
            # nothing to continue frame by frame: start over, reusing finished stages
            finish_run(output, "failed", error="restarted: no committed frame to continue")
    if point is not None:
        for writer in reopen_writers(output, point).values():
            writer.close()
    else:
        start_run(output, scene.tables, files=frame_files(plan) if checkpointed else [],
                  n_frames=scene.time.n_frames, restarted=bool(resume))
    try:
        result = _run(scene, output, plan, progress, point, reuse=resume)
    except BaseException as err:
        try:
            finish_run(output, "failed", error=err)
        except OSError as note_err:  # e.g. a full disk: keep the original error
            err.add_note(f"the manifest could not be marked failed: {note_err}")
        raise
    finish_run(output, "complete")
    return result


def _simulate(scene: Scene, cell: HeleShawCell, plan: dict[str, bool], film: Film,
              masks: ChannelMasks, dic: DICStage, output: Path, point: Any,
              progress: bool, result: RunResult) -> None:
    """Stage 3 and 4 together: one py-pde run carrying the mask, DIC and storage trackers."""
    from .stages import pressure as stage
    from .stages.simulate import drive_trackers, solve_pressure

    if not plan["pressure"]:
        if dic.trackers:
            drive_trackers(dic.trackers, scene.time.n_frames, scene.time.frame_interval, progress)
        return
    eq = stage.build_pde(scene, cell, plan)
    trackers = [stage.mask_tracker(eq, masks, scene, plan)] + dic.trackers
    if plan["advection"] or plan["compaction_source"]:
        trackers.append(stage.velocity_tracker(eq, scene, cell, dic.dic, film.experiment))
    result.results = output / "results.nc"
    storage = stage.storage_tracker(eq, scene, cell, plan, result.results, point)
    trackers.append(storage)
    checkpoint = None
    if not checkpoint_blockers(scene, plan):
        checkpoint = {"writers": {**dic.writers, "results.nc": storage},
                      "extra": dic.dic.state if plan["dic"] else None}
    solver, dt = solve_pressure(eq, scene, cell, trackers, storage=storage, checkpoint=checkpoint,
                                point=point, output=output, progress=progress,
                                edge_fractions=masks.edges)
    result.measurements.update(solver=solver, dt=dt)


def _stamp(scene: Scene, plan: dict[str, bool], result: RunResult) -> None:
    """Every stored file carries the scene, the plan and the package versions."""
    import json

    from ..io.checkpoint import package_versions
    from ..io.netcdf import CONVENTIONS, stamp_files

    attrs = {"Conventions": CONVENTIONS, **scene.as_attrs(), "components": json.dumps(plan),
             **{f"version_{k.replace('-', '_')}": v for k, v in package_versions().items()}}
    paths = [result.results] if result.results is not None else []
    paths += [p for p in result.files.values() if str(p).endswith(".nc")]
    stamp_files([p for p in paths if p is not None and Path(p).exists()], attrs)


def _derive(scene: Scene, cell: HeleShawCell, plan: dict[str, bool], output: Path,
            result: RunResult) -> None:
    """Stage 5: the files computed from the stored ones."""
    files = result.files
    if plan["profiles"]:
        files["analysis"] = write_profiles(result.results, output / "analysis.nc")
    if plan["patterns"]:
        files["patterns"] = write_patterns(result.results, output / "patterns.nc")
    if plan["rheology"]:
        files["rheology"] = write_rheology(
            result.results, files["dic"], files.get("compaction"), output / "rheology.nc",
            pixel_size=cell.pixel_size, frame_interval=scene.time.frame_interval)


def _compare_with_truth(film: Film, masks: ChannelMasks, output: Path, result: RunResult) -> None:
    """The error of every stage against the forward model's truth, kept in the summary
    and in ``truth_comparison.json`` (studies read it from there)."""
    import json

    from .compare import compare_with_truth

    truth = compare_with_truth(film.experiment, result.files, result.results,
                               image_masks=masks.image)
    result.measurements["truth"] = truth
    numbers = {k: v for k, v in truth.items() if isinstance(v, (int, float))}
    result.files["truth_comparison"] = output / "truth_comparison.json"
    result.files["truth_comparison"].write_text(json.dumps(numbers, indent=1) + "\n")


def _run(scene: Scene, output: Path, plan: dict[str, bool], progress: bool, point,
         reuse: bool = False) -> RunResult:
    """One run; ``point`` continues a checkpoint, ``reuse`` reopens finished stages."""
    result = RunResult(output, None, components=plan)
    timings = result.timings
    cell = cell_from_scene(scene)
    film = open_film(scene, cell, output, reuse=reuse, progress=progress)
    if film.experiment is not None:
        timings["virtual experiment"] = film.seconds
        result.files["truth"] = film.experiment.truth_path
    if film.note:
        result.measurements["image_shape_note"] = film.note
    masks = ChannelMasks(None)
    if plan["pressure"] or plan["segmentation"]:
        masks = channel_masks(scene, cell, film, grid=plan["pressure"])
        timings["channel masks"] = masks.seconds
    dic = DICStage()
    if plan["dic"]:
        dic = dic_trackers(scene, cell, plan, film, masks, output, point=point, reuse=reuse,
                           progress=progress)
        result.files.update(dic.files)
        if scene.analyses.scheduler:
            timings["distributed DIC"] = dic.seconds
    t0 = time.perf_counter()
    _simulate(scene, cell, plan, film, masks, dic, output, point, progress, result)
    timings["simulation and trackers"] = time.perf_counter() - t0
    _derive(scene, cell, plan, output, result)
    _stamp(scene, plan, result)
    if plan["figures"]:
        t0 = time.perf_counter()
        result.figures = draw_figures(result.results, result.files, output,
                                      scene.time.frame_interval)
        timings["figures"] = time.perf_counter() - t0
    if result.results is not None and plan["pressure"]:
        from .stages.accuracy import pressure_error_estimate

        t0 = time.perf_counter()
        result.measurements["pressure_error"] = pressure_error_estimate(
            result.results, cell, scene.time.frame_interval, plan, masks.image)
        timings["pressure error estimate"] = time.perf_counter() - t0
    if film.experiment is not None:
        t0 = time.perf_counter()
        _compare_with_truth(film, masks, output, result)
        timings["comparison with truth"] = time.perf_counter() - t0
    result.summary = write_summary(output, scene, result)
    return result
