"""The main job: run a scene from channel masks to stored pressure fields and figures.

Only what the scene asks for is built: the Laplace solve only when
``[analyses] laplace`` is on, advection/compaction terms only with a velocity source.
The run records in ``results.nc`` (global attribute ``components``) which parts were
included and which were left out.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .geometry import HeleShawCell
from .pdes import PorePressurePDE
from .scenes import Scene

__all__ = ["RunResult", "run_scene", "choose_solver"]

# fastest first; the first one that is registered with py-pde is used by "auto"
_PREFERRED_SOLVERS = ("exponential",)
# solvers whose propagator assumes a rate affine in P
_LINEAR_ONLY = ("exponential",)


@dataclass
class RunResult:
    """Where a run wrote its files and what it measured."""

    output: Path
    results: Path
    figures: list[Path] = field(default_factory=list)
    summary: Path | None = None
    components: dict[str, bool] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)


def choose_solver(eq: PorePressurePDE, frame_interval: float, name: str = "auto",
                  tolerance: float = 1e-4, dt: float | None = None) -> tuple[str, float | None, dict]:
    """Pick a py-pde solver, its step and options for one frame interval.

    ``auto`` takes the first registered solver of this package built for stiff
    problems; without one it falls back to explicit Euler at 90 % of its stability
    limit, with a step that divides the frame interval exactly.
    """
    from pde.solvers.base import SolverBase

    registered = SolverBase._subclasses
    if name == "auto":
        name = next((s for s in _PREFERRED_SOLVERS if s in registered
                     and not (eq.nonlinear and s in _LINEAR_ONLY)), "euler")
    if eq.nonlinear and name in _LINEAR_ONLY:
        raise ValueError(f"solver {name!r} needs a rate affine in P; the nonlinear (ideal-gas) "
                         "form needs another solver, e.g. 'euler'")
    if name not in registered:
        raise ValueError(f"unknown solver {name!r}; registered: {sorted(k for k in registered if not k.endswith('Solver'))}")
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


def _scene_masks(scene: Scene, cell: HeleShawCell) -> np.ndarray:
    frames = scene["frames"]
    n_frames = scene["time"]["n_frames"]
    if frames["source"] == "synthetic":
        from .virtual.fingers import growing_finger_masks

        return growing_finger_masks(cell.shape, n_frames, advance=frames["advance"], seed=frames["seed"])
    # folder of binary mask images
    from trackers.channel_mask import masks_on_grid

    images = _read_mask_folder(Path(frames["path"]), n_frames)
    return masks_on_grid(images, cell)


def _read_mask_folder(folder: Path, n_frames: int) -> list[np.ndarray]:
    import re

    import tifffile

    files = sorted(
        (p for p in folder.iterdir() if p.suffix.lower() in (".tif", ".tiff", ".npy")),
        key=lambda p: int(re.findall(r"\d+", p.stem)[-1]) if re.findall(r"\d+", p.stem) else -1,
    )
    if len(files) < n_frames:
        raise ValueError(
            f"the masks folder {folder} holds {len(files)} mask files but the scene asks "
            f"for {n_frames} frames"
        )
    images = []
    for path in files[:n_frames]:
        img = np.load(path) if path.suffix == ".npy" else tifffile.imread(path)
        images.append(np.asarray(img) > 0)
    shapes = {im.shape for im in images}
    if len(shapes) > 1:
        raise ValueError(f"the masks in {folder} have different sizes: {sorted(shapes)}")
    return images


def run_scene(scene: Scene, output: str | Path, *, progress: bool = True) -> RunResult:
    """Run a validated scene and write ``results.nc``, figures and ``summary.md``.

    Parameters
    ----------
    scene : Scene
        From :func:`pde_granular.scenes.load_scene`.
    output : path
        Output directory (created).
    progress : bool
        Show progress bars.
    """
    from trackers.channel_mask import ChannelMaskTracker
    from trackers.storage import PressureStorageTracker

    output = Path(output)
    output.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    c, m, inj, tm = scene["cell"], scene["material"], scene["injection"], scene["time"]
    cell = HeleShawCell(length=c["length"], width=c["width"], spacing=c["spacing"],
                        gap=c["gap"], pixel_size=c["pixel_size"])
    frame_interval, n_frames = float(tm["frame_interval"]), int(tm["n_frames"])

    t0 = time.perf_counter()
    masks = _scene_masks(scene, cell)
    timings["masks"] = time.perf_counter() - t0

    eq = PorePressurePDE(cell, inj["p_in"], m["diffusivity"], porosity=m["porosity"],
                         nonlinear=m["nonlinear"])
    components = {
        "channel_mask": True,
        "diffusion": True,
        "advection": False,  # no velocity source in this scene
        "compaction": False,
        "porosity_update": bool(m["update_porosity"]),
        "laplace": bool(scene["analyses"]["laplace"]),
        "dic": False,
    }
    laplace = None
    include = ["pressure", "channel_mask", "porosity", "diffusivity"]
    if components["laplace"]:
        from .references.steady import steady_pressure

        def laplace(mask):
            return steady_pressure(cell, eq.p_in, np.asarray(mask)).data

        include.append("laplace_pressure")

    results = output / "results.nc"
    solver, dt, options = choose_solver(eq, frame_interval, scene["solver"]["name"],
                                        scene["solver"]["tolerance"], scene["solver"]["dt"])
    store_interval = frame_interval * scene["analyses"]["store_every"]
    attrs = {**scene.as_attrs(),
             "components": json.dumps(components),
             "solver_name": solver}
    trackers = [
        ChannelMaskTracker(masks, frame_interval, pde=eq, update_porosity=m["update_porosity"]),
        PressureStorageTracker(results, eq, store_interval, include=tuple(include),
                               laplace=laplace, attrs=attrs),
    ]
    if progress:
        trackers.append("progress")
    t0 = time.perf_counter()
    eq.solve(eq.initial_state(), t_range=n_frames * frame_interval, dt=dt, solver=solver,
             backend="numba", tracker=trackers, **options)
    timings["simulation"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    figures = _draw_figures(results, output)
    timings["figures"] = time.perf_counter() - t0
    summary = _write_summary(output, scene, results, components, timings, solver, dt)
    return RunResult(output, results, figures, summary, components, timings)


def _draw_figures(results: Path, output: Path) -> list[Path]:
    """The paper's figures that the stored variables allow (see pde_granular.figures)."""
    import xarray as xr

    from .figures import save_all_figures

    with xr.open_dataset(results) as ds:
        return list(save_all_figures(ds, outdir=output).values())


def _write_summary(output: Path, scene: Scene, results: Path, components: dict[str, bool],
                   timings: dict[str, float], solver: str, dt: float | None) -> Path:
    import xarray as xr

    with xr.open_dataset(results) as ds:
        p = ds["pressure"]
        p_in = float(ds.attrs["p_in"])
        lines = [
            f"# Run summary: {scene.name}",
            "",
            f"{scene['scene']['description']}",
            "",
            f"- frames simulated: {scene['time']['n_frames']} at {scene['time']['frame_interval']} s",
            f"- records stored: {p.sizes['time']} in `{results.name}`",
            f"- solver: `{solver}`" + ("" if dt is None else f" (step {dt:.3g} s)"),
            f"- pressure range: [{float(p.min()):.6g}, {float(p.max()):.6g}] Pa (p_in = {p_in:.6g} Pa)",
            f"- final channel area: {float(ds['channel_mask'].isel(time=-1).sum()) * float(ds.attrs['spacing_x']) * float(ds.attrs['spacing_y']):.4g} m²",
            f"- final porosity: {float(ds['porosity'].isel(time=-1)):.4f}, diffusivity {float(ds['diffusivity'].isel(time=-1)):.4g} m²/s",
            "",
            "## Components",
            "",
        ]
        lines += [f"- {name}: {'included' if on else 'left out'}" for name, on in components.items()]
        lines += ["", "## Timings", ""] + [f"- {k}: {v:.2f} s" for k, v in timings.items()]
    path = output / "summary.md"
    path.write_text("\n".join(lines) + "\n")
    return path
