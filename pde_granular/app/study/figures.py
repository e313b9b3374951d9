"""The paper's cross-experiment figures, drawn from ``study.nc`` alone.

Fig. H (front depth against time, t_c marked; t_c against p_in), Figs. frontC and
frontD (α and ∇P_c against t/t_c, collapsed over pressures, with the paper's fits
and the study's own), Fig. B (s_L − s_D beside the rigid 1-D reference), Fig. G
bottom (mean C_dir against time) and the fractal dimension against p_in. Where a
setting has several seeds, the mean is drawn with a band of ± one standard deviation.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib.figure import Figure

from ...analysis.profiles import rigid_reference_depths
from ..figures import (CM, CM2_PER_KPA_S, KPA, KPA_PER_CM, PAPER_ALPHA_AFTER,
                       PAPER_ALPHA_BEFORE, PAPER_THRESHOLD_MIN)

__all__ = ["fit_alpha", "fit_threshold", "save_study_figures"]


def _mean_sd(da: xr.DataArray, keep=("p_in", "time")) -> tuple[xr.DataArray, xr.DataArray]:
    """Mean and standard deviation over the dimensions not in ``keep`` (the seeds)."""
    others = [d for d in da.dims if d not in keep]
    if not others:
        return da, xr.zeros_like(da)
    return da.mean(others, skipna=True), da.std(others, skipna=True)


def _series(ds: xr.Dataset, name: str, dim: str = "p_in"):
    """(setting value, mean curve, sd curve) for every value of ``dim``."""
    for value in ds[dim].values if dim in ds.dims else [None]:
        sub = ds[name].sel({dim: value}) if value is not None else ds[name]
        yield (value, *_mean_sd(sub, keep=("time",)))


def _band(ax, x, mean, sd, scale: float, label: str):
    ok = np.isfinite(mean)
    line, = ax.plot(x[ok], mean[ok] * scale, label=label)
    ax.fill_between(x[ok], (mean - sd)[ok] * scale, (mean + sd)[ok] * scale,
                    color=line.get_color(), alpha=0.2, lw=0)


def _label(value) -> str:
    return "all runs" if value is None else f"{value * KPA:g} kPa"


def _collapsed(ds: xr.Dataset, name: str) -> tuple[np.ndarray, np.ndarray]:
    """All (t/t_c, value) pairs of a fitted series, finite only."""
    t = ds["t_over_t_c"].broadcast_like(ds[name]).values.ravel()
    v = ds[name].values.ravel()
    ok = np.isfinite(t) & np.isfinite(v)
    return t[ok], v[ok]


def fit_alpha(s: np.ndarray, alpha: np.ndarray) -> dict[str, float]:
    """The study's fits of α [m²/(Pa s)] against s = t/t_c, as the paper's Fig. frontC:
    α = a·s before t_c (through the origin) and α = A·exp(−b·s) after, with errors."""
    out = {k: math.nan for k in ("a", "a_error", "A", "A_error", "b", "b_error")}
    before, after = (s > 0) & (s < 1), (s > 1) & (alpha > 0)
    if before.sum() >= 2:
        a = float(np.sum(s[before] * alpha[before]) / np.sum(s[before] ** 2))
        resid = alpha[before] - a * s[before]
        out["a"] = a
        out["a_error"] = float(np.sqrt(np.sum(resid ** 2) / (before.sum() - 1) / np.sum(s[before] ** 2)))
    if after.sum() >= 3:
        coef, cov = np.polyfit(s[after], np.log(alpha[after]), 1, cov=True)
        out["b"], out["b_error"] = float(-coef[0]), float(np.sqrt(cov[0, 0]))
        out["A"] = float(np.exp(coef[1]))
        out["A_error"] = float(out["A"] * np.sqrt(cov[1, 1]))
    return out


def fit_threshold(s: np.ndarray, threshold: np.ndarray) -> dict[str, float]:
    """∇P_c = c·s^(−1/2) before t_c (eq:thresh) [Pa/m], least squares, with its error."""
    before = (s > 0) & (s <= 1) & np.isfinite(threshold)
    if before.sum() < 2:
        return {"c": math.nan, "c_error": math.nan}
    basis = s[before] ** -0.5
    c = float(np.sum(basis * threshold[before]) / np.sum(basis ** 2))
    resid = threshold[before] - c * basis
    return {"c": c, "c_error": float(np.sqrt(np.sum(resid ** 2) / (before.sum() - 1) / np.sum(basis ** 2)))}


def _figure_front(ds: xr.Dataset) -> Figure:
    fig = Figure(figsize=(10, 4), constrained_layout=True)
    ax, ax_tc = fig.subplots(1, 2)
    t = ds["time"].values
    for value, mean, sd in _series(ds, "front_depth"):
        _band(ax, t, mean.values, sd.values, CM, _label(value))
    ax.set_xlabel("t (s)")
    ax.set_ylabel("compaction front x (cm)")
    ax.set_title("Fig. H: compaction front")
    tc = ds["compaction_time"]
    if "p_in" in tc.dims:
        mean, sd = _mean_sd(tc, keep=("p_in",))
        ax_tc.errorbar(ds["p_in"].values * KPA, mean.values * 1e3, yerr=sd.values * 1e3,
                       fmt="o-", capsize=3, label="study")
        for value, m in zip(ds["p_in"].values, mean.values):
            if math.isfinite(m):
                ax.axvline(m, color="0.5", ls=":", lw=0.8)
    ax_tc.set_xlabel("p_in (kPa)")
    ax_tc.set_ylabel("t_c (ms)")
    ax_tc.set_title("compaction time")
    ax.legend(fontsize=8)
    return fig


def _figure_alpha(ds: xr.Dataset) -> Figure:
    fig = Figure(figsize=(6, 4), constrained_layout=True)
    ax = fig.add_subplot()
    s, alpha = _collapsed(ds, "alpha_mobilised" if "alpha_mobilised" in ds else "alpha")
    ax.plot(s, alpha * CM2_PER_KPA_S, "o", ms=2, alpha=0.5, label="runs")
    grid = np.linspace(0, max(float(s.max()) if s.size else 1.0, 1.5), 200)
    ax.plot(grid, np.where(grid < 1, PAPER_ALPHA_BEFORE * grid,
                           PAPER_ALPHA_AFTER[0] * np.exp(-PAPER_ALPHA_AFTER[1] * grid)),
            "k--", lw=0.8, label="paper fits")
    f = fit_alpha(s, alpha)
    if math.isfinite(f["a"]):
        ax.plot(grid[grid < 1], f["a"] * grid[grid < 1] * CM2_PER_KPA_S, "r-",
                label=f"α = ({f['a'] * CM2_PER_KPA_S:.3g} ± {f['a_error'] * CM2_PER_KPA_S:.2g}) t/t_c")
    if math.isfinite(f["A"]):
        ax.plot(grid[grid > 1], f["A"] * np.exp(-f["b"] * grid[grid > 1]) * CM2_PER_KPA_S, "m-",
                label=f"α = {f['A'] * CM2_PER_KPA_S:.3g} exp(−({f['b']:.2f} ± {f['b_error']:.2f}) t/t_c)")
    ax.set_xlabel("t / t_c")
    ax.set_ylabel(r"$\alpha$ (cm$^2$/(kPa s))")
    ax.set_title("Fig. frontC: mobility collapsed over pressures")
    ax.legend(fontsize=7)
    return fig


def _figure_threshold(ds: xr.Dataset) -> Figure:
    fig = Figure(figsize=(6, 4), constrained_layout=True)
    ax = fig.add_subplot()
    name = "threshold_gradient_mobilised" if "threshold_gradient_mobilised" in ds else "threshold_gradient"
    s, thr = _collapsed(ds, name)
    ax.plot(s, thr * KPA_PER_CM, "o", ms=2, alpha=0.5, label="runs")
    grid = np.linspace(0.05, 1, 100)
    ax.plot(grid, PAPER_THRESHOLD_MIN / np.sqrt(grid), "k--", lw=0.8,
            label=f"paper: {PAPER_THRESHOLD_MIN} kPa/cm (t/t_c)$^{{-1/2}}$")
    f = fit_threshold(s, thr)
    if math.isfinite(f["c"]):
        ax.plot(grid, f["c"] / np.sqrt(grid) * KPA_PER_CM, "r-",
                label=f"study: ({f['c'] * KPA_PER_CM:.3g} ± {f['c_error'] * KPA_PER_CM:.2g}) "
                      "kPa/cm (t/t_c)$^{-1/2}$")
    ax.set_xlabel("t / t_c")
    ax.set_ylabel(r"$\nabla P_c$ (kPa/cm)")
    ax.set_title("Fig. frontD: threshold collapsed over pressures")
    ax.legend(fontsize=7)
    return fig


def _figure_depths(ds: xr.Dataset) -> Figure:
    fig = Figure(figsize=(6, 4), constrained_layout=True)
    ax = fig.add_subplot()
    t = ds["time"].values
    for value, mean, sd in _series(ds, "depth_difference"):
        _band(ax, t, mean.values, sd.values, CM, _label(value))
    if "diffusivity0" in ds and "length" in ds:
        d0 = float(np.nanmean(ds["diffusivity0"].values))
        length = float(np.nanmean(ds["length"].values))
        tt = np.linspace(max(t[t > 0].min(), 1e-4), t.max(), 200)
        ref_d, ref_l = rigid_reference_depths(tt, length, d0, 1.0)
        ax.plot(tt, (ref_l - ref_d) * CM, "k--", lw=0.8, label=f"rigid 1-D (D = {d0:.3g} m²/s)")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("$s_L - s_D$ (cm)")
    ax.set_title("Fig. B: characteristic depths")
    ax.legend(fontsize=8)
    return fig


def _figure_direction(ds: xr.Dataset) -> Figure:
    fig = Figure(figsize=(6, 3.5), constrained_layout=True)
    ax = fig.add_subplot()
    t = ds["time"].values
    for value, mean, sd in _series(ds, "direction_correlation_mean"):
        _band(ax, t, mean.values, sd.values, 1.0, _label(value))
    ax.set_ylim(-1.05, 1.05)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(r"$\langle C_{dir} \rangle$")
    ax.set_title("Fig. G: direction correlation, all experiments")
    ax.legend(fontsize=8)
    return fig


def _figure_fractal(ds: xr.Dataset) -> Figure:
    fig = Figure(figsize=(5, 3.5), constrained_layout=True)
    ax = fig.add_subplot()
    mean, sd = _mean_sd(ds["final_fractal_dimension"], keep=("p_in",))
    ax.errorbar(ds["p_in"].values * KPA, mean.values, yerr=sd.values, fmt="o-", capsize=3)
    ax.axhspan(1.5, 1.6, color="0.85", label="paper 1.5–1.6")
    ax.set_xlabel("p_in (kPa)")
    ax.set_ylabel("box-counting dimension")
    ax.set_title("fractal dimension of the final channel")
    ax.legend(fontsize=8)
    return fig


# name -> (figure, variables it needs)
_FIGURES = {
    "fig_study_H_front": (_figure_front, ("front_depth", "compaction_time")),
    "fig_study_frontC_alpha": (_figure_alpha, ("alpha", "t_over_t_c")),
    "fig_study_frontD_threshold": (_figure_threshold, ("threshold_gradient", "t_over_t_c")),
    "fig_study_B_depths": (_figure_depths, ("depth_difference",)),
    "fig_study_G_direction": (_figure_direction, ("direction_correlation_mean",)),
    "fig_study_fractal": (_figure_fractal, ("final_fractal_dimension", "p_in")),
}


def save_study_figures(study: xr.Dataset, outdir: Path, *, dpi: int = 120) -> dict[str, Path]:
    """Write every cross-experiment figure that ``study.nc`` has the variables for."""
    written = {}
    for name, (draw, needs) in _FIGURES.items():
        if not all(v in study.variables for v in needs):
            continue
        path = Path(outdir) / f"{name}.png"
        draw(study).savefig(path, dpi=dpi)
        written[name] = path
    return written
