"""The paper's figures, drawn from stored NetCDF results.

One function per figure; each takes the stored ``xarray.Dataset``s of a run and
returns a :class:`matplotlib.figure.Figure` (created without pyplot, so nothing is
shown and no global state is kept; rendering is headless through Agg).
:func:`save_all_figures` writes every figure the available data allow.

Inputs (SI, names as written by the trackers):

* ``pressure_ds``: dims ``time, x, y``; ``pressure`` [Pa], ``channel_mask``,
  optional ``laplace_pressure`` [Pa], ``diffusivity`` [m² s⁻¹]; attributes ``p_in``,
  ``length``, ``width``.
* ``dic_ds``: dims ``time, y, x`` (m); ``u``, ``v``, ``u_total``, ``v_total`` [m],
  ``vx``, ``vy`` [m s⁻¹], strain rates ``volumetric_rate``, ``shear_rate`` [s⁻¹].
* ``analysis_ds`` (optional): results of the analysis trackers or of
  :func:`trackers.compaction.compaction_from_dataset`,
  :func:`pde_granular.analysis.profiles.depth_analysis` and
  :func:`trackers.coupling.rheology_from_datasets` (names in
  :mod:`trackers.analysis_trackers`); what it lacks is computed from the stored
  fields.

Axes use the paper's display units (cm, kPa, kPa/cm, cm²/(kPa·s)); the data stay SI.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Callable

import numpy as np
import xarray as xr
from matplotlib.figure import Figure

from ..analysis.profiles import (
    depth_analysis,
    gradient_magnitude,
    rigid_reference_depths,
    width_averaged_profile,
)

__all__ = [
    "figure_profiles",
    "figure_characteristic_depths",
    "figure_velocity_gradient_maps",
    "figure_direction_correlation",
    "figure_compaction_front",
    "figure_strain_rate_maps",
    "figure_alpha",
    "figure_threshold",
    "save_all_figures",
    "FIGURES",
]

# display conversions (the paper's units)
CM = 1e2  # m -> cm
KPA = 1e-3  # Pa -> kPa
KPA_PER_CM = 1e-5  # Pa/m -> kPa/cm
CM2_PER_KPA_S = 1e7  # m²/(Pa s) -> cm²/(kPa s)

#: paper's fits (Fig. frontC, frontD), drawn as references: α in cm²/(kPa s)
PAPER_ALPHA_BEFORE = 9.8  # α = 9.8 t/t_c for t < t_c
PAPER_ALPHA_AFTER = (41.68, 1.61)  # α = 41.68 exp(−1.61 t/t_c) for t > t_c
PAPER_THRESHOLD_MIN = 1.5  # ∇P_c = 1.5 kPa/cm sqrt(t_c/t) for t <= t_c (eq:thresh)


def _require_dic(dic_ds, figure: str, variables=()) -> xr.Dataset:
    if dic_ds is None:
        raise ValueError(
            f"{figure} needs DIC data (image correlation of the packing), but this run "
            "had no DIC: `dic_ds` is None"
        )
    missing = [v for v in variables if v not in dic_ds]
    if missing:
        raise KeyError(f"{figure} needs the DIC variables {missing}; found {sorted(dic_ds.data_vars)}")
    return dic_ds


def _require(ds: xr.Dataset, figure: str, variables) -> None:
    missing = [v for v in variables if v not in ds]
    if missing:
        raise KeyError(f"{figure} needs the variables {missing}; found {sorted(ds.data_vars)}")


def _pick_times(times: np.ndarray, n: int, select=None) -> np.ndarray:
    """Indices of the frames to show: the requested times, else n spread over the run."""
    times = np.asarray(times, dtype=float)
    if select is not None:
        idx = [int(np.argmin(np.abs(times - t))) for t in np.atleast_1d(select)]
        return np.unique(idx)
    if times.size <= n:
        return np.arange(times.size)
    return np.unique(np.round(np.linspace(0, times.size - 1, n)).astype(int))


def _positive_max(values) -> float:
    """Upper end of a colour scale: the largest finite value, 1 if there is none."""
    values = np.asarray(values, dtype=float)
    top = np.nanmax(values) if np.isfinite(values).any() else 0.0
    return float(top) if top > 0 else 1.0


def _check_pair(pressure_ds: xr.Dataset, dic_ds: xr.Dataset) -> None:
    from trackers.coupling import check_same_domain, match_frames

    check_same_domain(pressure_ds, dic_ds)
    match_frames(pressure_ds["time"].values, dic_ds["time"].values)


def _analysis_var(analysis_ds, name):
    if analysis_ds is not None and name in analysis_ds:
        da = analysis_ds[name]
        return da.dropna("time", how="all") if "time" in da.dims else da
    return None


def _compaction_time(dic_ds, analysis_ds) -> float:
    if analysis_ds is not None and "compaction_time" in analysis_ds.attrs:
        return float(analysis_ds.attrs["compaction_time"])
    if dic_ds is not None and "u_total" in dic_ds:
        from trackers.compaction import compaction_from_dataset

        return float(compaction_from_dataset(dic_ds).attrs["compaction_time"])
    return math.nan


# --- Fig. A -------------------------------------------------------------------------
def figure_profiles(pressure_ds: xr.Dataset, dic_ds=None, analysis_ds=None, *,
                    times=None, n_times: int = 6) -> Figure:
    """Fig. A: width-averaged profiles P_x(x) of the diffusing and Laplace fields."""
    _require(pressure_ds, "Fig. A", ["pressure"])
    t = pressure_ds["time"].values
    x = pressure_ds["x"].values
    fig = Figure(figsize=(6, 4), constrained_layout=True)
    ax = fig.add_subplot()
    for k in _pick_times(t, n_times, times):
        prof = width_averaged_profile(pressure_ds["pressure"].isel(time=k))
        ax.plot(x * CM, prof * KPA, "r--", lw=1)
        if "laplace_pressure" in pressure_ds:
            lap = width_averaged_profile(pressure_ds["laplace_pressure"].isel(time=k))
            ax.plot(x * CM, lap * KPA, "b-", lw=1)
        ax.annotate(f"{t[k] * 1e3:.0f} ms", (x[np.argmin(np.abs(prof - prof.max() / np.e))] * CM,
                                            prof.max() / np.e * KPA), fontsize=7)
    ax.plot([], [], "r--", label="diffusing")
    if "laplace_pressure" in pressure_ds:
        ax.plot([], [], "b-", label="Laplace")
    ax.set_xlabel("x (cm)")
    ax.set_ylabel("$P_x$ (kPa)")
    ax.set_title(f"Pressure profiles, $P_{{in}}$ = {float(pressure_ds.attrs.get('p_in', np.nan)) * KPA:g} kPa")
    ax.legend()
    return fig


# --- Fig. B -------------------------------------------------------------------------
def figure_characteristic_depths(pressure_ds: xr.Dataset, dic_ds=None, analysis_ds=None, *,
                                 diffusivity: float | None = None) -> Figure:
    """Fig. B: s_L, s_D and s_L − s_D against time, with the rigid 1-D reference."""
    depths = analysis_ds if analysis_ds is not None and "depth_diffusing" in analysis_ds else None
    if depths is None:
        depths = depth_analysis(pressure_ds)
    s_d = depths["depth_diffusing"].dropna("time", how="all")
    p_in = float(pressure_ds.attrs.get("p_in", depths.attrs.get("p_in", np.nan)))
    length = float(pressure_ds.attrs.get("length", pressure_ds["x"].values[-1]
                                         + 0.5 * np.diff(pressure_ds["x"].values[:2])[0]))
    if diffusivity is None:
        if "diffusivity" in pressure_ds:
            diffusivity = float(np.ravel(pressure_ds["diffusivity"].values)[0])
        else:
            diffusivity = float(pressure_ds.attrs.get("diffusivity", 0.32))
    fig = Figure(figsize=(6, 4), constrained_layout=True)
    ax = fig.add_subplot()
    t = s_d["time"].values
    ax.plot(t, s_d.values * CM, "r--", label="$s_D$ (diffusing)")
    if "depth_laplace" in depths:
        s_l = depths["depth_laplace"].dropna("time", how="all")
        ax.plot(s_l["time"], s_l.values * CM, "b-", label="$s_L$ (Laplace)")
        diff = depths["depth_difference"].dropna("time", how="all")
        ax.plot(diff["time"], diff.values * CM, "k:", label="$s_L - s_D$")
    t_ref = np.linspace(max(t.min(), 1e-4), max(t.max(), 1e-3), 200) if t.size else np.array([1e-3])
    ref_d, ref_l = rigid_reference_depths(t_ref, length, diffusivity, p_in)
    ax.plot(t_ref, (ref_l - ref_d) * CM, "g--", label=f"$s_L - s_D$, rigid 1-D (D = {diffusivity:.3g} m²/s)")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("depth (cm)")
    ax.set_title("Characteristic depths ($P_x = P_{in}/e$)")
    ax.legend(fontsize=8)
    return fig


# --- Fig. CD ------------------------------------------------------------------------
def figure_velocity_gradient_maps(pressure_ds: xr.Dataset, dic_ds=None, analysis_ds=None, *,
                                  times=None, n_times: int = 4) -> Figure:
    """Fig. CD: |v_g| (DIC) and |∇P| of the diffusing and Laplace fields."""
    dic_ds = _require_dic(dic_ds, "Fig. CD", ["vx", "vy"])
    _require(pressure_ds, "Fig. CD", ["pressure"])
    _check_pair(pressure_ds, dic_ds)
    from trackers.coupling import match_frames

    d_times = dic_ds["time"].values
    rows = _pick_times(d_times, n_times, times)
    index = match_frames(pressure_ds["time"].values, d_times)
    fields = ["pressure"] + (["laplace_pressure"] if "laplace_pressure" in pressure_ds else [])
    p_in = float(pressure_ds.attrs["p_in"])
    p_out = float(pressure_ds.attrs.get("p_out", 0.0))
    gx, gy = pressure_ds["x"].values, pressure_ds["y"].values
    spacing = (gx[1] - gx[0], gy[1] - gy[0])
    x, y = dic_ds["x"].values, dic_ds["y"].values
    fig = Figure(figsize=(3.2 * (1 + len(fields)), 1.8 * len(rows) + 0.6), constrained_layout=True)
    axes = fig.subplots(len(rows), 1 + len(fields), squeeze=False)
    for r, k in enumerate(rows):
        speed = np.hypot(dic_ds["vx"].isel(time=k).transpose("y", "x").values,
                         dic_ds["vy"].isel(time=k).transpose("y", "x").values)
        # magnitudes: colour scale from zero, so a uniform field shows as uniform
        im = axes[r, 0].pcolormesh(x * CM, y * CM, speed, shading="auto", cmap="viridis",
                                   vmin=0.0, vmax=_positive_max(speed))
        fig.colorbar(im, ax=axes[r, 0], label="|v| (m/s)", shrink=0.8)
        axes[r, 0].set_ylabel(f"t = {d_times[k] * 1e3:.0f} ms\ny (cm)")
        j = int(index[k])
        mask = (pressure_ds["channel_mask"].isel(time=j).transpose("x", "y").values.astype(bool)
                if "channel_mask" in pressure_ds else None)
        for c, name in enumerate(fields, start=1):
            p = pressure_ds[name].isel(time=j).transpose("x", "y").values
            mag = gradient_magnitude(p, spacing, p_in, p_out, mask)
            shown = mag.T * KPA_PER_CM
            im = axes[r, c].pcolormesh(gx * CM, gy * CM, shown, shading="auto", cmap="magma",
                                       vmin=0.0, vmax=_positive_max(shown))
            fig.colorbar(im, ax=axes[r, c], label="|∇P| (kPa/cm)", shrink=0.8)
    axes[0, 0].set_title("|v| (DIC)")
    for c, name in enumerate(fields, start=1):
        axes[0, c].set_title("|∇P| " + ("diffusing" if name == "pressure" else "Laplace"))
    for ax in axes[-1]:
        ax.set_xlabel("x (cm)")
    for ax in axes.ravel():
        ax.set_aspect("equal")
    return fig


# --- rheology (G, frontC, frontD) ---------------------------------------------------
def _rheology(pressure_ds, dic_ds, analysis_ds, figure: str, needed: str) -> xr.Dataset:
    got = _analysis_var(analysis_ds, needed)
    if got is not None:
        return analysis_ds
    dic_ds = _require_dic(dic_ds, figure, ["u", "v", "vx", "vy"])
    from trackers.coupling import rheology_from_datasets

    return rheology_from_datasets(pressure_ds, dic_ds)


def figure_direction_correlation(pressure_ds: xr.Dataset, dic_ds=None, analysis_ds=None) -> Figure:
    """Fig. G: mean direction correlation C_dir between −∇P and u_g against time."""
    if _analysis_var(analysis_ds, "direction_correlation_mean") is None:
        _require_dic(dic_ds, "Fig. G", ["u", "v"])
    rheo = _rheology(pressure_ds, dic_ds, analysis_ds, "Fig. G", "direction_correlation_mean")
    c = rheo["direction_correlation_mean"].dropna("time", how="all")
    fig = Figure(figsize=(6, 3.5), constrained_layout=True)
    ax = fig.add_subplot()
    ax.plot(c["time"], c.values, "o-", ms=3)
    ax.axhline(1.0, color="0.6", lw=0.8)
    ax.set_ylim(-1.05, 1.05)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(r"$\langle C_{dir} \rangle$")
    ax.set_title(r"Direction correlation of $-\nabla P$ and $\vec u_g$")
    return fig


def _time_axis(t: np.ndarray, t_c: float) -> tuple[np.ndarray, str]:
    if math.isfinite(t_c) and t_c > 0:
        return t / t_c, f"$t/t_c$ ($t_c$ = {t_c * 1e3:.0f} ms)"
    return t, "t (s)  [compaction front never reached the outlet: no $t_c$]"


def _fitted_series(pressure_ds, dic_ds, analysis_ds, figure: str, name: str):
    """A fitted quantity over time for Figs. frontC/D: its values (frames without a fit
    dropped), their standard errors (or None), the time axis, its label and t_c."""
    if _analysis_var(analysis_ds, name) is None:
        _require_dic(dic_ds, figure, ["vx", "vy"])
    rheo = _rheology(pressure_ds, dic_ds, analysis_ds, figure, name)
    values = rheo[name].dropna("time", how="all")
    err = rheo[f"{name}_error"].sel(time=values["time"]).values if f"{name}_error" in rheo else None
    t_c = _compaction_time(dic_ds, analysis_ds if analysis_ds is not None else rheo)
    tt, label = _time_axis(values["time"].values, t_c)
    return values, err, tt, label, t_c


def figure_alpha(pressure_ds: xr.Dataset, dic_ds=None, analysis_ds=None) -> Figure:
    """Fig. frontC: fitted α of |v| = α|∇P| + c against t/t_c, with the paper's fits."""
    a, err, tt, label, t_c = _fitted_series(pressure_ds, dic_ds, analysis_ds, "Fig. frontC", "alpha")
    fig = Figure(figsize=(6, 4), constrained_layout=True)
    ax = fig.add_subplot()
    ax.errorbar(tt, a.values * CM2_PER_KPA_S, yerr=None if err is None else err * CM2_PER_KPA_S,
                fmt="o", ms=3, capsize=2, label="fit")
    if math.isfinite(t_c):
        s = np.linspace(0, max(tt.max(), 1.0), 200)
        ref = np.where(s < 1, PAPER_ALPHA_BEFORE * s,
                       PAPER_ALPHA_AFTER[0] * np.exp(-PAPER_ALPHA_AFTER[1] * s))
        ax.plot(s, ref, "k--", lw=0.8, label="paper fits")
    ax.set_xlabel(label)
    ax.set_ylabel(r"$\alpha$ (cm$^2$/(kPa s))")
    ax.set_title(r"$|\vec v_g| = \alpha |\nabla P| + c$ ahead of the channel tip")
    ax.legend()
    return fig


def figure_threshold(pressure_ds: xr.Dataset, dic_ds=None, analysis_ds=None) -> Figure:
    """Fig. frontD: threshold gradient ∇P_c = −c/α against t/t_c (eq:thresh)."""
    g, err, tt, label, t_c = _fitted_series(pressure_ds, dic_ds, analysis_ds, "Fig. frontD",
                                            "threshold_gradient")
    fig = Figure(figsize=(6, 4), constrained_layout=True)
    ax = fig.add_subplot()
    ax.errorbar(tt, g.values * KPA_PER_CM, yerr=None if err is None else err * KPA_PER_CM,
                fmt="o", ms=3, capsize=2, label="fit")
    if math.isfinite(t_c):
        s = np.linspace(0.05, 1.0, 100)
        ax.plot(s, PAPER_THRESHOLD_MIN / np.sqrt(s), "k-", lw=0.8,
                label=r"paper: 1.5 kPa/cm $\sqrt{t_c/t}$")
    ax.set_xlabel(label)
    ax.set_ylabel(r"$\nabla P_c$ (kPa/cm)")
    ax.set_title(r"Threshold gradient $\nabla P_c = -c/\alpha$")
    ax.legend()
    return fig


# --- Fig. H -------------------------------------------------------------------------
def figure_compaction_front(pressure_ds=None, dic_ds=None, analysis_ds=None) -> Figure:
    """Fig. H: depth of the compaction front against time, with t_c."""
    front = _analysis_var(analysis_ds, "front_depth")
    t_c = math.nan
    if front is None:
        dic_ds = _require_dic(dic_ds, "Fig. H", ["u_total", "v_total"])
        from trackers.compaction import compaction_from_dataset

        comp = compaction_from_dataset(dic_ds)
        front = comp["front_depth"]
        t_c = float(comp.attrs["compaction_time"])
    else:
        t_c = float(analysis_ds.attrs.get("compaction_time", math.nan))
    fig = Figure(figsize=(6, 4), constrained_layout=True)
    ax = fig.add_subplot()
    ax.plot(front["time"], front.values * CM, "o-", ms=3, label="compaction front")
    if math.isfinite(t_c):
        ax.axvline(t_c, color="k", ls="--", lw=0.8, label=f"$t_c$ = {t_c * 1e3:.0f} ms")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("front depth x (cm)")
    ax.set_title("Compacted zone (appendix A2)")
    ax.legend()
    return fig


# --- Fig. EF ------------------------------------------------------------------------
def figure_strain_rate_maps(pressure_ds=None, dic_ds=None, analysis_ds=None, *,
                            times=None, n_times: int = 4) -> Figure:
    """Fig. EF: volumetric strain-rate and shear-rate maps from DIC."""
    dic_ds = _require_dic(dic_ds, "Fig. EF", ["volumetric_rate", "shear_rate"])
    if pressure_ds is not None:
        _check_pair(pressure_ds, dic_ds)
    t = dic_ds["time"].values
    rows = _pick_times(t, n_times, times)
    x, y = dic_ds["x"].values, dic_ds["y"].values
    fig = Figure(figsize=(7, 1.8 * len(rows) + 0.6), constrained_layout=True)
    axes = fig.subplots(len(rows), 2, squeeze=False)
    for r, k in enumerate(rows):
        for c, (name, label) in enumerate((("volumetric_rate", r"$\dot\epsilon_v$ (1/s)"),
                                           ("shear_rate", r"$\dot\gamma_{xy}$ (1/s)"))):
            data = dic_ds[name].isel(time=k).transpose("y", "x").values
            lim = _positive_max(np.abs(data))
            im = axes[r, c].pcolormesh(x * CM, y * CM, data, shading="auto", cmap="RdBu_r",
                                       vmin=-lim, vmax=lim)
            fig.colorbar(im, ax=axes[r, c], label=label, shrink=0.8)
            axes[r, c].set_aspect("equal")
        axes[r, 0].set_ylabel(f"t = {t[k] * 1e3:.0f} ms\ny (cm)")
    axes[0, 0].set_title("volumetric strain rate")
    axes[0, 1].set_title("shear rate")
    for ax in axes[-1]:
        ax.set_xlabel("x (cm)")
    return fig


#: figure name -> (function, needs DIC)
FIGURES: dict[str, tuple[Callable[..., Figure], bool]] = {
    "fig_A_profiles": (figure_profiles, False),
    "fig_B_characteristic_depths": (figure_characteristic_depths, False),
    "fig_CD_velocity_gradient": (figure_velocity_gradient_maps, True),
    "fig_G_direction_correlation": (figure_direction_correlation, True),
    "fig_H_compaction_front": (figure_compaction_front, True),
    "fig_EF_strain_rates": (figure_strain_rate_maps, True),
    "fig_frontC_alpha": (figure_alpha, True),
    "fig_frontD_threshold": (figure_threshold, True),
}


def save_all_figures(pressure_ds: xr.Dataset, dic_ds: xr.Dataset | None = None,
                     analysis_ds: xr.Dataset | None = None,
                     outdir: str | os.PathLike = ".", *, dpi: int = 120) -> dict[str, Path]:
    """Write every figure the data allow as PNG into ``outdir``.

    Figures that need DIC are skipped when ``dic_ds`` is None, and Fig. EF when
    the DIC data hold no strain rates. The rheology and compaction analyses are
    computed once and shared between the figures.

    Returns
    -------
    dict
        Figure name -> path of the written PNG.
    """
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    shared = analysis_ds
    if dic_ds is not None:
        _check_pair(pressure_ds, dic_ds)
        pieces = [] if analysis_ds is None else [analysis_ds]
        attrs = {} if analysis_ds is None else dict(analysis_ds.attrs)
        if analysis_ds is None or "front_depth" not in analysis_ds:
            if "u_total" in dic_ds:
                from trackers.compaction import compaction_from_dataset

                comp = compaction_from_dataset(dic_ds)
                pieces.append(comp[["front_depth", "zone_area", "front_speed"]])
                attrs.setdefault("compaction_time", comp.attrs["compaction_time"])
        if analysis_ds is None or "alpha" not in analysis_ds:
            if all(v in dic_ds for v in ("u", "v", "vx", "vy")):
                from trackers.coupling import rheology_from_datasets

                t_c = attrs.get("compaction_time", math.nan)
                rheo = rheology_from_datasets(
                    pressure_ds, dic_ds,
                    compaction_time=t_c if math.isfinite(t_c) else None)
                pieces.append(rheo)
        if pieces:
            shared = xr.merge(pieces, join="outer", compat="override", combine_attrs="drop")
            shared.attrs.update(attrs)
    written = {}
    for name, (func, needs_dic) in FIGURES.items():
        if needs_dic and dic_ds is None:
            continue
        if func is figure_strain_rate_maps and not all(
                v in dic_ds for v in ("volumetric_rate", "shear_rate")):
            continue
        fig = func(pressure_ds, dic_ds, shared)
        path = outdir / f"{name}.png"
        fig.savefig(path, dpi=dpi)
        written[name] = path
    return written
