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
         f"from the {estimate['source']}, the paper's Crank–Nicolson in time); "
         f"Richardson estimate for order {estimate['order']:g}:"),
        (f"- maximum over the packing: {estimate['max']:.3g} p_in "
         f"(plain difference {estimate['max_difference']:.3g} p_in)"),
        f"- RMS over the packing: {estimate['rms']:.3g} p_in",
    ]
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
        lines.append(f"- {name}: `{Path(path).name}`")
    lines += _error_lines(result.measurements.get("pressure_error"))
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
