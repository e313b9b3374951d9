"""``summary.md``: what a run measured, its error against a truth, what it left out."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import xarray as xr

__all__ = ["write_summary"]


def _pressure_lines(results: Path, measurements: dict[str, Any]) -> list[str]:
    with xr.open_dataset(results) as ds:
        p = ds["pressure"]
        p_in = float(ds.attrs["p_in"])
        area = float(ds["channel_mask"].isel(time=-1).sum()) * float(ds.attrs["spacing_x"]) \
            * float(ds.attrs["spacing_y"])
        step = measurements.get("dt")
        return [
            f"- pressure records stored: {p.sizes['time']} in `{results.name}`",
            f"- solver: `{measurements.get('solver')}`"
            + ("" if step is None else f" (step {step:.3g} s)"),
            f"- pressure range: [{float(p.min()):.6g}, {float(p.max()):.6g}] Pa (p_in = {p_in:.6g} Pa)",
            f"- final channel area: {area:.4g} m²",
            f"- final porosity {float(ds['porosity'].isel(time=-1)):.4f}, diffusivity "
            f"{float(ds['diffusivity'].isel(time=-1)):.4g} m²/s",
        ]


def _fit_lines(rheology: Path, truth: dict | None) -> list[str]:
    """Both Bingham fits (eq:alphafit), each labelled as what it is, with α and ∇P_c."""
    import numpy as np

    true_thr = (truth or {}).get("threshold_true_mean_Pa_per_m")
    with xr.open_dataset(rheology) as ds:
        window = float(ds.attrs.get("velocity_window_s", float("nan"))) * 1e3
        lines = [f"Velocities averaged over {window:.3g} ms windows (the paper's Figs. CD, "
                 "frontC); medians over the frames with a fit:", "",
                 "| fit | α (cm²/(kPa·s)) | ∇P_c (kPa/cm) | frames |", "|---|---|---|---|"]
        fitted = {}
        for suffix, label in (("", "all-points fit (the project's reading of the paper): "
                                   "every point ahead of the tip"),
                              ("_mobilised", "mobilised-points fit: the points faster than "
                                             "5x the velocity noise")):
            if f"alpha{suffix}" not in ds:
                continue
            alpha = ds[f"alpha{suffix}"].values
            thr = ds[f"threshold_gradient{suffix}"].values
            ok = np.isfinite(alpha)
            a = float(np.median(alpha[ok])) * 1e7 if ok.any() else float("nan")
            fitted[suffix] = g = (float(np.nanmedian(thr)) * 1e-5 if np.isfinite(thr).any()
                                  else float("nan"))
            lines.append(f"| {label} | {a:.3g} | {g:.3g} | {int(ok.sum())} |")
    if true_thr is not None and fitted:
        put_in = true_thr * 1e-5
        said = ", ".join(f"the {name} fit {fitted[key]:.3g} ({100 * fitted[key] / put_in:.0f} %)"
                         for key, name in (("", "all-points"), ("_mobilised", "mobilised-points"))
                         if key in fitted)
        lines += ["", f"The virtual experiment put in ∇P_c = {put_in:.3g} kPa/cm on average; "
                  f"{said}. The all-points fit includes the points resting below the "
                  "disordered threshold, which flatten its line."]
    return lines


def _compaction_lines(compaction: Path) -> list[str]:
    """t_c (the front at the DIC's outlet edge) and the mean front speed (Fig. H)."""
    import math

    with xr.open_dataset(compaction) as ds:
        t_c = float(ds.attrs.get("compaction_time", math.nan))
        speed = float(ds.attrs.get("mean_front_speed", math.nan))
        front = float(ds["front_depth"].max()) if ds.sizes.get("time") else math.nan
        edge = float(ds["outlet_edge"].isel(time=-1)) if "outlet_edge" in ds else math.nan
    told = (f"t_c = {t_c * 1e3:.0f} ms" if math.isfinite(t_c) else
            f"t_c not reached (front at most {front * 1e2:.1f} cm, outlet edge "
            f"{edge * 1e2:.1f} cm)")
    return [f"- compaction time {told}: the front at the DIC's outlet edge (last column "
            "with data, at most one subset radius before the last column)",
            f"- mean front speed {speed:.3g} m/s "
            + ("(up to t_c)" if math.isfinite(t_c) else "(whole run)")]


def _pattern_lines(results: Path) -> list[str]:
    """Box-counting dimension of the final channel, with its fit range and error."""
    from trackers.patterns import box_counting_dimension, inlet_connected_channel

    with xr.open_dataset(results) as ds:
        mask = ds["channel_mask"].isel(time=-1).transpose("y", "x").values.astype(bool)
        dx = float(ds.attrs.get("spacing_x", float(ds["x"][1] - ds["x"][0])))
    channel = inlet_connected_channel(mask)
    try:
        box = box_counting_dimension(channel, min_size=2)
    except ValueError as err:
        return [f"- fractal dimension of the final channel: not measurable ({err})"]
    lo, hi = int(box.box_sizes[0]), int(box.box_sizes[-1])
    return [f"- fractal dimension of the final channel (box counting on the grid mask): "
            f"D = {box.dimension:.3f} ± {box.dimension_error:.3f}, boxes of {lo}–{hi} "
            f"cells ({lo * dx * 1e2:.3g}–{hi * dx * 1e2:.3g} cm), {box.box_sizes.size} "
            "sizes (paper's group: 1.5–1.6 at moderate, 1.7–1.8 at high pressure)"]


def _direction_lines(rheology: Path) -> list[str]:
    """C_dir per 1 ms frame and per 2.5 % of channel growth (Fig. G)."""
    import numpy as np

    with xr.open_dataset(rheology) as ds:
        if "direction_correlation_mean" not in ds:
            return []
        frame = ds["direction_correlation_mean"].values
        lines = [f"- C_dir (eq:dotprod): median {np.nanmedian(frame):.3f} over "
                 f"{int(np.isfinite(frame).sum())} frames of 1 ms"]
        if "direction_correlation_interval_mean" in ds:
            iv = ds["direction_correlation_interval_mean"].values
            lines.append(f"- C_dir over {iv.size} intervals of "
                         f"{100 * float(ds.attrs.get('growth_step', 0.025)):g} % channel "
                         f"growth: {np.nanmin(iv):.3f} to {np.nanmax(iv):.3f}")
    return lines


def _paper_analyses(result) -> list[str]:
    """The section on the paper's analyses: fits, t_c, C_dir, fractal dimension, figures."""
    files, lines = result.files, []
    if "compaction" in files and Path(files["compaction"]).exists():
        lines += _compaction_lines(Path(files["compaction"]))
    if "rheology" in files and Path(files["rheology"]).exists():
        lines += _direction_lines(Path(files["rheology"]))
    if result.results is not None and Path(result.results).exists():
        lines += _pattern_lines(Path(result.results))
    if result.figures:
        lines.append("- figures: " + ", ".join(f"`{Path(f).name}`" for f in result.figures))
    if "rheology" in files and Path(files["rheology"]).exists():
        lines += ["", "### Bingham fits ahead of the channel tip", ""]
        lines += _fit_lines(Path(files["rheology"]), result.measurements.get("truth"))
    return ["", "## The paper's analyses", ""] + lines if lines else []


def _where(path: Path, output: Path) -> Path:
    """A file's place relative to the run folder (``virtual/truth.nc``), else as it is."""
    try:
        return path.resolve().relative_to(Path(output).resolve())
    except ValueError:
        return path


def _error_lines(estimate: dict[str, Any] | None) -> list[str]:
    """The run's pressure error estimated on a finer grid (independent of its solver)."""
    if not estimate:
        return []
    lines = ["", "## Pressure error of the run's own discretisation", ""]
    if "skipped" in estimate:
        return lines + [f"- not estimated: {estimate['skipped']}"]
    lines += [
        (f"- first {estimate['frames']} frames repeated on a grid of "
         f"{estimate['fine_spacing'] * 1e3:.3g} mm (x{estimate['factor']} finer, channel "
         f"from the {estimate['source']}, the paper's Crank–Nicolson in time), compared at "
         f"each frame's time before its new channel cells act; Richardson estimate for "
         f"order {estimate['order']:g}:"),
        f"- RMS over the packing: {estimate['rms']:.3g} p_in",
    ]
    if "max_beyond_corners" in estimate:
        lines += [
            (f"- maximum beyond one cell from the channel's re-entrant corners: "
             f"{estimate['max_beyond_corners']:.3g} p_in"),
            (f"- maximum at those corners (the free cells within one cell of a corner of the "
             f"grid's channel or of the image's, {estimate['corner_cells']} over the frames): "
             f"{estimate['max_corners']:.3g} p_in"),
        ]
    if "max_invaded" in estimate:
        lines.append(
            f"- next to the cells the channel reached one frame before (1 ms of transient): "
            f"{estimate['max_invaded']:.3g} p_in; beyond the corners without them: "
            f"{estimate['max_beyond_corners_settled']:.3g} p_in")
    lines.append(f"- maximum over the packing: {estimate['max']:.3g} p_in "
                 f"(plain difference {estimate['max_difference']:.3g} p_in)")
    if "analytic_max" in estimate:
        lines.append(f"- before the channel forms ({estimate['analytic_frames']} frames): "
                     f"{estimate['analytic_max']:.3g} p_in against the exact 1-D solution")
    return lines


def write_summary(output: Path, scene, result) -> Path:
    """Write ``output/summary.md`` for a finished run (a ``RunResult``)."""
    lines = [f"# Run summary: {scene.name}", "", f"{scene.scene.description}", ""]
    lines.append(f"- frames: {scene.time.n_frames} at {scene.time.frame_interval} s")
    if result.results is not None and Path(result.results).exists():
        lines += _pressure_lines(result.results, result.measurements)
    for name, path in result.files.items():
        lines.append(f"- {name}: `{_where(Path(path), output)}`")
    lines += _error_lines(result.measurements.get("pressure_error"))
    lines += _paper_analyses(result)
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
