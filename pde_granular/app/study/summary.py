"""``study.md``: a table per injection pressure, mean ± sd over the seeds, beside the
paper's values where the study is of the virtual experiment."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import xarray as xr

from .figures import fit_alpha, fit_threshold

__all__ = ["PAPER_COMPACTION_TIME", "write_study_summary"]

#: the paper's t_c [s] at 50, 100, 150, 200, 250 kPa (Fig. H)
PAPER_COMPACTION_TIME = {50e3: 0.380, 100e3: 0.240, 150e3: 0.230, 200e3: 0.250, 250e3: 0.170}

# (variable, heading, scale, format)
_ROWS = (
    ("compaction_time", "t_c (ms)", 1e3, "{:.0f}"),
    ("mean_front_speed", "front speed (m/s)", 1.0, "{:.2f}"),
    ("final_fractal_dimension", "fractal dim.", 1.0, "{:.2f}"),
    ("median_alpha", "α median (cm²/(kPa s))", 1e7, "{:.3g}"),
    ("median_threshold", "∇P_c median (kPa/cm)", 1e-5, "{:.3g}"),
    ("truth_pressure_error", "pressure err. / p_in", 1.0, "{:.1e}"),
    ("truth_mask_iou_min", "mask IoU min", 1.0, "{:.3f}"),
    ("truth_dic_rms_still_px", "DIC RMS rest (px)", 1.0, "{:.4f}"),
)


def _mean_sd(values: np.ndarray, scale: float, fmt: str) -> str:
    values = values[np.isfinite(values)] * scale
    if values.size == 0:
        return "—"
    if values.size == 1:
        return fmt.format(values[0])
    return f"{fmt.format(values.mean())} ± {fmt.format(values.std(ddof=1))}"


def write_study_summary(study: xr.Dataset, path: Path, *, name: str = "") -> Path:
    """Write the study's Markdown summary (see the module description)."""
    ds = study.copy()
    alpha = "alpha_mobilised" if "alpha_mobilised" in ds else "alpha"
    thr = "threshold_gradient_mobilised" if "threshold_gradient_mobilised" in ds else "threshold_gradient"
    if alpha in ds:
        ds["median_alpha"] = ds[alpha].median("time", skipna=True)
    if thr in ds:
        ds["median_threshold"] = ds[thr].median("time", skipna=True)
    rows = [r for r in _ROWS if r[0] in ds]
    virtual = any(v.startswith("truth_") for v in ds.data_vars)
    settings = ds["p_in"].values if "p_in" in ds.dims else [None]
    heading = ["p_in (kPa)", "runs"] + [r[1] for r in rows] + (["paper t_c (ms)"] if virtual else [])
    lines = [f"# Study summary: {name}", "",
             "Mean ± standard deviation over the runs of each setting, from `study.nc`.", "",
             "| " + " | ".join(heading) + " |", "|" + "---|" * len(heading)]
    for p in settings:
        sub = ds.sel(p_in=p) if p is not None else ds
        names = np.atleast_1d(sub["run_name"].values) if "run_name" in sub else np.array([])
        n = int(sum(1 for v in names.ravel() if isinstance(v, str) and v))
        cells = ["all" if p is None else f"{p * 1e-3:g}", str(n)]
        cells += [_mean_sd(np.atleast_1d(sub[v].values).astype(float), s, f) for v, _, s, f in rows]
        if virtual:
            paper = PAPER_COMPACTION_TIME.get(float(p)) if p is not None else None
            cells.append("—" if paper is None else f"{paper * 1e3:.0f}")
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "## Fits collapsed over pressures (Figs. frontC, frontD)", ""]
    if "t_over_t_c" in ds and alpha in ds:
        s = ds["t_over_t_c"].broadcast_like(ds[alpha]).values.ravel()
        fa = fit_alpha(s, ds[alpha].values.ravel())
        ft = fit_threshold(s, ds[thr].values.ravel()) if thr in ds else {"c": math.nan, "c_error": math.nan}
        lines += [
            f"- α = a·t/t_c before t_c: a = {fa['a'] * 1e7:.3g} ± {fa['a_error'] * 1e7:.2g} "
            "cm²/(kPa s) (paper 9.8)",
            f"- α = A·exp(−b·t/t_c) after t_c: A = {fa['A'] * 1e7:.3g} cm²/(kPa s), "
            f"b = {fa['b']:.3g} ± {fa['b_error']:.2g} (paper 41.68, 1.61)",
            f"- ∇P_c = c·(t/t_c)^−1/2 before t_c: c = {ft['c'] * 1e-5:.3g} ± "
            f"{ft['c_error'] * 1e-5:.2g} kPa/cm (paper ≈ 1.5)",
            "- the fits use the mobilised-points rheology where the runs stored it; NaN where "
            "no run reached t_c",
        ]
    path.write_text("\n".join(lines) + "\n")
    return path
