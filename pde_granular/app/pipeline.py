"""The main job: run a scene from frames (or masks) to stored fields, figures and a summary.

Only what the scene asks for is built. The plan (:func:`plan_components`) decides
from the scene which parts run: the pressure PDE and its terms (advection and
compaction only with a velocity source), the Laplace solve (only when profiles or
storage compare with it), DIC (only when an analysis needs displacements), strains,
compaction and rheology. Parts left out are never constructed or compiled, and the
run records in ``results.nc`` (global attribute ``components``) and in
``summary.md`` what was included and what was left out.

Files written into the output directory:

``results.nc``
    pressure fields (dims ``time, x, y``), see :mod:`trackers.storage`.
``dic.nc``, ``strain.nc``
    DIC and strain fields (dims ``time, y, x``), see :mod:`trackers.dic_tracker`.
``analysis.nc``, ``compaction.nc``
    width-averaged profiles and characteristic depths; compaction zone and front.
``rheology.nc``
    Bingham fits per DIC frame, see :func:`trackers.coupling.rheology_dataset`.
``*.png``
    the paper's figures that the stored variables allow (:mod:`pde_granular.app.figures`).
``summary.md``
    what was measured, and for a virtual experiment the error of each stage.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..geometry import HeleShawCell
from .scenes import Scene

__all__ = ["RunResult", "run_scene", "choose_solver", "plan_components", "LaplaceCache",
           "usable_solvers"]

# fastest first; the first one that is registered with py-pde is used by "auto"
_PREFERRED_SOLVERS = ("exponential",)
# solvers whose propagator assumes a rate affine in P
_LINEAR_ONLY = ("exponential",)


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


def plan_components(scene: Scene) -> dict[str, bool]:
    """Which parts a scene needs; everything not listed as True is left out."""
    a, m, f = scene["analyses"], scene["material"], scene["frames"]
    images = f["source"] in ("images", "virtual")
    pressure = bool(a["pressure"])
    velocity = pressure and m["velocity"] != "none"
    needs_dic = images and (a["dic"] or a["strain"] or a["compaction"] or a["rheology"]
                            or (velocity and m["velocity"] == "dic"))
    return {
        "virtual_experiment": f["source"] == "virtual",
        "segmentation": images and pressure,
        "pressure": pressure,
        "diffusion": pressure,
        "nonlinear": pressure and bool(m["nonlinear"]),
        "advection": velocity and bool(m["advection"]),
        "compaction_source": velocity and bool(m["compaction"]),
        "porosity_update": pressure and bool(m["update_porosity"]),
        "laplace": pressure and bool(a["laplace"]),
        "profiles": pressure and bool(a["profiles"]),
        "dic": bool(needs_dic),
        "strain": bool(needs_dic and a["strain"]),
        "compaction_zone": bool(needs_dic and a["compaction"]),
        "rheology": bool(needs_dic and a["rheology"] and pressure),
        "patterns": pressure and bool(a["patterns"]),
        "figures": bool(a["figures"]),
    }


# registered with py-pde but of no use here: stochastic and MPI-only stepping
_UNSUITABLE_SOLVERS = ("milstein", "explicit_mpi")


def usable_solvers() -> list[str]:
    """py-pde's registered solvers by their short names (this package's included),
    less those that do not apply to this deterministic, single-process problem."""
    from pde.solvers import registered_solvers

    return sorted(name for name in registered_solvers()
                  if not name[0].isupper() and name not in _UNSUITABLE_SOLVERS)


def choose_solver(eq, frame_interval: float, name: str = "auto",
                  tolerance: float = 1e-4, dt: float | None = None) -> tuple[str, float | None, dict]:
    """Pick a py-pde solver, its step and options for one frame interval.

    ``auto`` takes the first registered solver of this package built for stiff
    problems (the exponential integrator, for rates affine in P); otherwise explicit
    Euler at 90 % of its stability limit, with a step that divides the frame
    interval exactly.
    """
    registered = usable_solvers()
    if name == "auto":
        name = next((s for s in _PREFERRED_SOLVERS if s in registered
                     and not (eq.nonlinear and s in _LINEAR_ONLY)), "euler")
    if eq.nonlinear and name in _LINEAR_ONLY:
        raise ValueError(f"solver {name!r} needs a rate affine in P; the nonlinear (ideal-gas) "
                         "form needs another solver, e.g. 'euler'")
    if name not in registered:
        raise ValueError(f"unknown solver {name!r}; choose one of {sorted(registered)}")
    options: dict[str, Any] = {}
    if name in _PREFERRED_SOLVERS:
        # these integrate each interval between interrupts exactly; with no step
        # py-pde also fires the trackers at their own times only (its tolerance is
        # half a step otherwise, which would move mask changes by up to half a frame)
        options["tolerance"] = float(tolerance)
        step = None if dt is None else float(dt)
    else:
        limit = 1.8 / eq.stiffness()
        step = float(dt) if dt is not None else frame_interval / int(np.ceil(frame_interval / limit))
    return name, step, options


class LaplaceCache:
    """Steady pressure of a channel mask, solved once per distinct mask.

    Storage and profile analyses both ask for the Laplace field of the same frame;
    the solve (a sparse LU of the whole grid) is by far the costlier part.
    """

    def __init__(self, cell: HeleShawCell, p_in: float):
        self.cell, self.p_in = cell, p_in
        self._key: bytes | None = None
        self._value: np.ndarray | None = None
        self.solves = 0

    def __call__(self, mask) -> np.ndarray:
        from ..references.steady import steady_pressure

        mask = np.zeros(self.cell.shape, bool) if mask is None else np.asarray(mask, bool)
        key = np.packbits(mask).tobytes()
        if key != self._key:
            self._value = steady_pressure(self.cell, self.p_in, mask).data.copy()
            self._key = key
            self.solves += 1
        return self._value


def _cell_from_scene(scene: Scene) -> HeleShawCell:
    c = scene["cell"]
    return HeleShawCell(length=c["length"], width=c["width"], spacing=c["spacing"],
                        gap=c["gap"], pixel_size=c["pixel_size"])


def _read_mask_folder(folder: Path, n_frames: int) -> list[np.ndarray]:
    from trackers.frames import FrameSource

    source = FrameSource(folder)
    if len(source) < n_frames:
        raise ValueError(f"the masks folder {folder} holds {len(source)} masks but the scene "
                         f"asks for {n_frames} frames")
    return [source[k] > 0 for k in range(n_frames)]


def _grid_masks_from_frames(frames, cell: HeleShawCell, n_frames: int, threshold: float):
    """Segment each frame against frame 0 (the paper's 30 % rule), map onto the grid."""
    from trackers.segmentation import segment_channel

    first = frames[0]
    image_masks = np.empty((n_frames,) + first.shape, dtype=bool)
    grid = np.empty((n_frames,) + cell.shape, dtype=bool)
    for k in range(n_frames):
        image_masks[k] = segment_channel(frames[k], first, threshold)
        grid[k] = cell.mask_from_image(image_masks[k])
    return grid, image_masks


def checkpoint_blockers(scene: Scene, plan: dict[str, bool]) -> list[str]:
    """Why a run of this scene is not checkpointed frame by frame (empty: it is).

    Such a run still resumes (:func:`run_scene`), by starting over with what it
    finished before the stop: the virtual experiment and the distributed DIC pairs.
    """
    out = []
    if not plan["pressure"]:
        out.append("there is no pressure simulation to checkpoint (a DIC-only scene)")
    if plan["dic"] and scene["analyses"]["scheduler"]:
        out.append("the DIC is distributed (its job in dic_job/ resumes by itself)")
    if plan["dic"] and scene["material"]["velocity"] == "dic":
        out.append("the pressure is advected with the in-loop DIC velocity")
    return out


def _frame_files(plan: dict[str, bool]) -> list[str]:
    """The NetCDF files a run appends to frame by frame (and commits per frame)."""
    files = ["results.nc"] if plan["pressure"] else []
    if plan["dic"]:
        files.append("dic.nc")
    if plan["strain"]:
        files.append("strain.nc")
    if plan["compaction_zone"]:
        files.append("compaction.nc")
    return files


def run_scene(scene: Scene, output: str | Path, *, progress: bool = True,
              resume: bool = False) -> RunResult:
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
    """
    from ..io.checkpoint import (
        CHECKPOINT_NAME, check_resumable, finish_run, reopen_writers, resume_point, start_run)

    output = Path(output)
    plan = plan_components(scene)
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
        start_run(output, scene.tables, files=_frame_files(plan) if checkpointed else [],
                  n_frames=scene["time"]["n_frames"], restarted=bool(resume))
    try:
        result = _run(scene, output, plan, progress, point, reuse=resume)
    except BaseException as err:
        finish_run(output, "failed", error=err)
        raise
    finish_run(output, "complete")
    return result


def _run(scene: Scene, output: Path, plan: dict[str, bool], progress: bool, point,
         reuse: bool = False) -> RunResult:
    """One run; ``point`` continues a checkpoint, ``reuse`` reopens finished stages."""
    timings: dict[str, float] = {}
    cell = _cell_from_scene(scene)
    tm, fr = scene["time"], scene["frames"]
    frame_interval, n_frames = float(tm["frame_interval"]), int(tm["n_frames"])
    result = RunResult(output, None, components=plan, timings=timings)

    # 1. frames: virtual experiment, folder of images, masks or synthetic fingers
    experiment = None
    frames = None
    if plan["virtual_experiment"]:
        from ..virtual.experiment import load_virtual_experiment, run_virtual_experiment

        v = scene["virtual"]
        thresholds = {k: v[k] for k in ("threshold_mean", "threshold_width") if v[k] is not None}
        t0 = time.perf_counter()
        if reuse:
            # the scene equals the stored one, so a finished forward run is this one
            try:
                experiment = load_virtual_experiment(output / "virtual")
            except (OSError, ValueError, KeyError):
                experiment = None
        if experiment is None:
            experiment = run_virtual_experiment(
                output / "virtual", p_in=scene["injection"]["p_in"], n_frames=n_frames,
                length=cell.length, width=cell.width, spacing=cell.spacings[0],
                pixel_size=cell.pixel_size, frame_interval=frame_interval, eta=v["eta"],
                growth_rate=v["growth_rate"], gap=cell.gap, tracer_fraction=v["tracer_fraction"],
                noise=v["noise"], blur=v["blur"], bit_depth=v["bit_depth"], seed=v["seed"],
                progress=progress, **thresholds)
        timings["virtual experiment"] = time.perf_counter() - t0
        result.files["truth"] = experiment.truth_path
        frames_path = experiment.frames_dir
    elif fr["source"] == "images":
        frames_path = Path(fr["path"])
    if plan["virtual_experiment"] or fr["source"] == "images":
        from trackers.frames import FrameSource

        frames = FrameSource(frames_path)
        if len(frames) < n_frames:
            raise ValueError(f"the film at {frames_path} has {len(frames)} frames but the scene "
                             f"asks for {n_frames}")
        expected = cell.image_shape()
        if frames.shape != expected and not plan["virtual_experiment"]:
            # the scale follows from the image, so only warn through the summary
            result.measurements["image_shape_note"] = (
                f"frames are {frames.shape} px; the cell at pixel_size {cell.pixel_size} m/px "
                f"spans {expected} px")

    trackers: list[Any] = []
    frame_writers: dict[str, Any] = {}  # file name -> tracker appending to it per frame
    eq = None
    laplace = None
    image_masks = None
    if plan["pressure"]:
        from trackers.channel_mask import ChannelMaskTracker
        from trackers.storage import PressureStorageTracker

        from ..pdes import PorePressurePDE

        t0 = time.perf_counter()
        if fr["source"] == "synthetic":
            from ..virtual.fingers import growing_finger_masks

            masks = growing_finger_masks(cell.shape, n_frames, advance=fr["advance"], seed=fr["seed"])
        elif fr["source"] == "masks":
            from trackers.channel_mask import masks_on_grid

            masks = masks_on_grid(_read_mask_folder(Path(fr["path"]), n_frames), cell)
        else:
            masks, image_masks = _grid_masks_from_frames(frames, cell, n_frames, fr["threshold"])
        timings["channel masks"] = time.perf_counter() - t0

        m = scene["material"]
        velocity = np.zeros((2,) + cell.shape) if plan["advection"] or plan["compaction_source"] else None
        eq = PorePressurePDE(cell, scene["injection"]["p_in"], m["diffusivity"],
                             porosity=m["porosity"], nonlinear=m["nonlinear"], velocity=velocity,
                             advection=plan["advection"], compaction=plan["compaction_source"])
        if plan["laplace"]:
            laplace = LaplaceCache(cell, eq.p_in)
        store_interval = frame_interval * scene["analyses"]["store_every"]
        include = ["pressure", "channel_mask", "porosity", "diffusivity"]
        if plan["laplace"]:
            include.append("laplace_pressure")
        result.results = output / "results.nc"
        attrs = {**scene.as_attrs(), "components": json.dumps(plan)}
        trackers.append(ChannelMaskTracker(masks, frame_interval, pde=eq,
                                           update_porosity=plan["porosity_update"]))
    if plan["dic"]:
        from trackers.dic_tracker import DICTracker, StrainTracker

        a = scene["analyses"]
        if a["scheduler"]:
            # correlate the whole film first, distributed; the trackers then replay it
            from trackers.dic_replay import DICReplayTracker

            from .distributed import correlate_sequence

            t0 = time.perf_counter()
            dic_path = correlate_sequence(
                frames_path, output / "dic_job", frame_interval, cell,
                block_size=a["block_size"], scheduler=a["scheduler"],
                subset_radius=a["subset_radius"], step=a["subset_step"],
                channel_threshold=fr["threshold"], progress=progress, resume=reuse)
            timings["distributed DIC"] = time.perf_counter() - t0
            dic = DICReplayTracker(dic_path, frame_interval)
            result.files["dic"] = Path(dic_path)
        else:
            dic = DICTracker(frames, frame_interval, cell, output / "dic.nc",
                             subset_radius=a["subset_radius"], step=a["subset_step"],
                             channel_threshold=fr["threshold"])
            result.files["dic"] = output / "dic.nc"
        trackers.append(dic)
        frame_writers["dic.nc"] = dic
        if plan["strain"]:
            frame_writers["strain.nc"] = StrainTracker(dic, output / "strain.nc")
            trackers.append(frame_writers["strain.nc"])
            result.files["strain"] = output / "strain.nc"
        if plan["compaction_zone"]:
            from trackers.analysis_trackers import CompactionTracker

            # the paper's threshold is a tenth of a pixel (70 µm at 0.7 mm/px)
            # t_c: the front reaches the last DIC column (subsets cannot reach the wall)
            frame_writers["compaction.nc"] = CompactionTracker(
                dic, output / "compaction.nc", threshold=cell.pixel_size / 10,
                interrupts=frame_interval)
            trackers.append(frame_writers["compaction.nc"])
            result.files["compaction"] = output / "compaction.nc"
        if point is not None:
            dic.resume({k: v for k, v in point.extra.items() if k.startswith("dic_")},
                       point.records["dic.nc"])
            for name in ("strain.nc", "compaction.nc"):
                if name in frame_writers:
                    frame_writers[name].resume(point.records[name])
    if eq is not None:
        if plan["advection"] or plan["compaction_source"]:
            from trackers.velocity import VelocityTracker, dic_velocity_on_grid

            if scene["material"]["velocity"] == "dic":
                def velocity_source(k, t, _dic=dic):
                    res = _dic.last_result
                    return None if res is None else dic_velocity_on_grid(res, cell)
            else:
                truth_velocity = np.nan_to_num(experiment.velocity)

                def velocity_source(k, t):
                    # the velocity of the frame starting at t_k ends at t_{k+1}
                    return truth_velocity[min(k + 1, n_frames - 1)]
            trackers.append(VelocityTracker(velocity_source, eq, frame_interval))
        storage = PressureStorageTracker(
            result.results, eq, store_interval, include=tuple(include), laplace=laplace,
            attrs={**attrs, "solver_name": "pending"},
            resume=None if point is None else (point.records["results.nc"], point.t))
        trackers.append(storage)
        frame_writers["results.nc"] = storage

    t0 = time.perf_counter()
    if eq is not None:
        solver, dt, options = choose_solver(eq, frame_interval, scene["solver"]["name"],
                                            scene["solver"]["tolerance"], scene["solver"]["dt"])
        storage.attrs["solver_name"] = solver
        state, t_start = eq.initial_state(), 0.0
        if not checkpoint_blockers(scene, plan):
            from pde import ScalarField
            from trackers.checkpoint import CheckpointTracker

            if point is not None:
                eq.set_porosity(point.porosity, update_diffusivity=False)
                eq.set_diffusivity(point.diffusivity)
                state, t_start = ScalarField(cell.grid, point.state), point.t
            # last in the list: every file has flushed this frame when it commits
            trackers.append(CheckpointTracker(
                output, eq, frame_interval, interrupts=store_interval, writers=frame_writers,
                extra=dic.state if plan["dic"] else None,
                skip_until=None if point is None else point.t))
        if progress:
            trackers.append("progress")
        eq.solve(state, t_range=(t_start, (n_frames - 1) * frame_interval), dt=dt,
                 solver=solver, backend="numba", tracker=trackers, **options)
        stop = eq.diagnostics.get("controller", {})
        if stop.get("stop_reason") == "User interrupted simulation":
            # py-pde ends its loop quietly on Ctrl-C; the run is not complete
            raise KeyboardInterrupt(
                f"simulation interrupted at t = {eq.diagnostics.get('last_tracker_time')} s")
        result.measurements["solver"] = solver
        result.measurements["dt"] = dt
    elif trackers:
        # no pressure: the same trackers, driven frame by frame without a PDE
        _drive_trackers(trackers, n_frames, frame_interval, progress)
    timings["simulation and trackers"] = time.perf_counter() - t0
    if plan["profiles"]:
        # from the stored frames, the same numbers a profile tracker would give, and
        # nothing to checkpoint: a resumed run recomputes them from the whole file
        import xarray as xr

        from ..analysis import depth_analysis

        with xr.open_dataset(result.results) as pressure:
            analysis = depth_analysis(pressure)
        analysis.attrs["title"] = "pressure profiles and characteristic depths"
        analysis["time"].attrs.update(units="s", long_name="time since the start of injection")
        analysis["x"].attrs.update(units="m", long_name="distance from the inlet along the flow")
        result.files["analysis"] = output / "analysis.nc"
        analysis.to_netcdf(result.files["analysis"])

    if plan["rheology"]:
        result.files["rheology"] = _write_rheology(result, output, cell, frame_interval)
    if plan["figures"]:
        t0 = time.perf_counter()
        result.figures = _draw_figures(result, output, frame_interval)
        timings["figures"] = time.perf_counter() - t0
    if experiment is not None:
        from .compare import compare_with_truth

        t0 = time.perf_counter()
        result.measurements["truth"] = compare_with_truth(experiment, result.files, result.results,
                                                          image_masks=image_masks)
        timings["comparison with truth"] = time.perf_counter() - t0
    result.summary = _write_summary(output, scene, result)
    return result


def _write_rheology(result: RunResult, output: Path, cell: HeleShawCell,
                    frame_interval: float) -> Path:
    """Bingham fits of every DIC frame (the paper's and the mobilised one), stored."""
    import math

    from trackers.coupling import rheology_dataset

    import xarray as xr

    t_c = math.nan
    if "compaction" in result.files:
        with xr.open_dataset(result.files["compaction"]) as compaction:
            t_c = float(compaction.attrs.get("compaction_time", math.nan))
    with xr.open_dataset(result.results) as pressure, xr.open_dataset(result.files["dic"]) as dic:
        rheo = rheology_dataset(pressure, _at_stored_frames(dic, pressure, frame_interval),
                                threshold=cell.pixel_size / 10,
                                compaction_time=t_c if math.isfinite(t_c) else None)
    path = output / "rheology.nc"
    rheo.to_netcdf(path)
    return path


def _at_stored_frames(dic, pressure, frame_interval: float):
    """The DIC frames at which the pressure was stored (all of them unless
    ``store_every > 1``): fits and figures need ∇P at the DIC frame."""
    frames = np.rint(dic["time"].values / frame_interval)
    stored = np.isin(frames, np.rint(pressure["time"].values / frame_interval))
    return dic if stored.all() else dic.isel(time=np.flatnonzero(stored))


def _drive_trackers(trackers: list, n_frames: int, frame_interval: float, progress: bool) -> None:
    """Call the trackers at every frame time as a py-pde run would, with no state."""
    from tqdm.auto import tqdm

    info: dict[str, Any] = {"controller": {"t_start": 0.0, "t_end": (n_frames - 1) * frame_interval}}
    for tracker in trackers:
        tracker.initialize(None, info)
    try:
        for k in tqdm(range(n_frames), disable=not progress, desc="frames", unit="frame"):
            for tracker in trackers:
                tracker.handle(None, k * frame_interval)
    finally:
        for tracker in trackers:
            tracker.finalize(info)


def _open(path: Path | None):
    import xarray as xr

    return None if path is None or not Path(path).exists() else xr.open_dataset(path)


def _draw_figures(result: RunResult, output: Path, frame_interval: float) -> list[Path]:
    """The paper's figures that the stored variables allow (see pde_granular.app.figures)."""
    import xarray as xr

    from .figures import save_all_figures

    if result.results is None:
        return []
    pressure = _open(result.results)
    dic_file = _open(result.files.get("dic"))
    strain = _open(result.files.get("strain"))
    dic = dic_file
    if dic is not None and strain is not None:
        dic = xr.merge([dic, strain[["volumetric_rate", "shear_rate"]]], join="left",
                       combine_attrs="override")
    if dic is not None:
        dic = _at_stored_frames(dic, pressure, frame_interval)
    compaction = _open(result.files.get("compaction"))
    rheology = _open(result.files.get("rheology"))
    # the stored fits, not a second computation inside the figures
    analysis = xr.merge([ds for ds in (compaction, rheology) if ds is not None], join="outer",
                        compat="override", combine_attrs="override") \
        if compaction is not None or rheology is not None else None
    try:
        return list(save_all_figures(pressure, dic, analysis, outdir=output).values())
    finally:
        for ds in (pressure, dic_file, strain, compaction, rheology):
            if ds is not None:
                ds.close()


def _write_summary(output: Path, scene: Scene, result: RunResult) -> Path:
    lines = [f"# Run summary: {scene.name}", "", f"{scene['scene']['description']}", ""]
    tm = scene["time"]
    lines.append(f"- frames: {tm['n_frames']} at {tm['frame_interval']} s")
    ds = _open(result.results)
    if ds is not None:
        with ds:
            p = ds["pressure"]
            p_in = float(ds.attrs["p_in"])
            area = float(ds["channel_mask"].isel(time=-1).sum()) * float(ds.attrs["spacing_x"]) \
                * float(ds.attrs["spacing_y"])
            lines += [
                f"- pressure records stored: {p.sizes['time']} in `{result.results.name}`",
                f"- solver: `{result.measurements.get('solver')}`"
                + ("" if result.measurements.get("dt") is None else f" (step {result.measurements['dt']:.3g} s)"),
                f"- pressure range: [{float(p.min()):.6g}, {float(p.max()):.6g}] Pa (p_in = {p_in:.6g} Pa)",
                f"- final channel area: {area:.4g} m²",
                f"- final porosity {float(ds['porosity'].isel(time=-1)):.4f}, diffusivity "
                f"{float(ds['diffusivity'].isel(time=-1)):.4g} m²/s",
            ]
    for name, path in result.files.items():
        lines.append(f"- {name}: `{Path(path).name}`")
    truth = result.measurements.get("truth")
    if truth:
        lines += ["", "## Error against the virtual experiment's ground truth", "",
                  "| stage | measure | value |", "|---|---|---|"]
        lines += [f"| {stage} | {measure} | {value} |" for stage, measure, value in truth.get("table", [])]
    lines += ["", "## Components", ""]
    lines += [f"- {name}: {'included' if on else 'left out'}" for name, on in result.components.items()]
    lines += ["", "## Timings", ""] + [f"- {k}: {v:.2f} s" for k, v in result.timings.items()]
    path = output / "summary.md"
    path.write_text("\n".join(lines) + "\n")
    return path
