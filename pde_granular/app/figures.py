"""The paper's figures, drawn from stored NetCDF results.

One function per figure; each takes the stored ``xarray.Dataset``s of a run and
returns a :class:`matplotlib.figure.Figure` (created without pyplot, so nothing is
shown and no global state is kept; rendering is headless through Agg).
:func:`save_all_figures` writes every figure the available data allow.

Inputs (SI, names as written by the trackers):

* ``pressure_ds``: dims ``time, x, y``; ``pressure`` [Pa], ``channel_mask``,
  optional ``laplace_pressure`` [Pa], ``diffusivity`` [m² s⁻¹]; attributes ``p_in``,
  ``length``, ``width``.
* ``dic_ds``: dims ``time, y, x`` (m); ``u``, ``v`` (the 1 ms increments),
  ``u_total``, ``v_total`` [m], ``vx``, ``vy`` [m s⁻¹], strain rates
  ``volumetric_rate``, ``shear_rate`` [s⁻¹] and, for Fig. J, the incremental strains
  ``volumetric_increment``, ``gamma_xy_increment`` (computed from ``u``, ``v`` when
  absent); the stored files leave the velocities and rates to the reader
  (:func:`pde_granular.io.derived.open_stored` adds them). Figs. CD, frontA and frontB show the velocity averaged over the paper's
  10 ms windows (:func:`trackers.coupling.windowed_velocity`; a dataset already
  averaged, attribute ``velocity_window_frames``, is used as it is), the strain and
  ``C_dir`` maps the 1 ms increments, as in the paper.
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
from matplotlib.patches import Rectangle

from ..io.schema import subset_dims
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
    "figure_velocity_profiles",
    "figure_transverse_profiles",
    "figure_stick_slip",
    "save_all_figures",
    "FIGURES",
]

# display conversions (the paper's units)
CM = 1e2  # m -> cm
KPA = 1e-3  # Pa -> kPa
KPA_PER_CM = 1e-5  # Pa/m -> kPa/cm
CM2_PER_KPA_S = 1e7  # m²/(Pa s) -> cm²/(kPa s)

#: legend of the fitted points of Figs. frontC/D: the fit over every point ahead of the
#: tip; the paper says only "linear fits to the average velocity magnitude as function
#: of pressure gradient", so which points enter is the project's reading
ALL_POINTS_LABEL = "all-points fit (the project's reading of the paper)"
#: the paper's published fits (Fig. frontC, frontD), drawn as references: α in cm²/(kPa s)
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


def _windowed(dic_ds: xr.Dataset) -> tuple[xr.Dataset, str]:
    """The DIC data with the velocities over the paper's 10 ms windows, and a label.

    Frames kept only every n-th cannot be averaged here (the window needs the
    consecutive frames): then the 1 ms velocities are shown, and the label says so.
    """
    from trackers.coupling import windowed_velocity

    try:
        dic_ds = windowed_velocity(dic_ds)
    except ValueError:
        dic_ds = windowed_velocity(dic_ds, 1)
    ms = float(dic_ds.attrs["velocity_window_s"]) * 1e3
    return dic_ds, f"{ms:.3g} ms mean"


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

    dic_ds, window = _windowed(dic_ds)

    d_times = dic_ds["time"].values
    rows = _pick_times(d_times, n_times, times)
    index = match_frames(pressure_ds["time"].values, d_times)
    fields = ["pressure"] + (["laplace_pressure"] if "laplace_pressure" in pressure_ds else [])
    p_in = float(pressure_ds.attrs["p_in"])
    p_out = float(pressure_ds.attrs.get("p_out", 0.0))
    gx, gy = pressure_ds["x"].values, pressure_ds["y"].values
    spacing = (gx[1] - gx[0], gy[1] - gy[0])
    x, y = _subset_xy(dic_ds)
    fig = Figure(figsize=(3.2 * (1 + len(fields)), 1.8 * len(rows) + 0.6), constrained_layout=True)
    axes = fig.subplots(len(rows), 1 + len(fields), squeeze=False)
    for r, k in enumerate(rows):
        speed = np.hypot(dic_ds["vx"].isel(time=k).transpose(*subset_dims(dic_ds)).values,
                         dic_ds["vy"].isel(time=k).transpose(*subset_dims(dic_ds)).values)
        # magnitudes: colour scale from zero, so a uniform field shows as uniform
        im = axes[r, 0].pcolormesh(x * CM, y * CM, speed, shading="auto", cmap="viridis",
                                   vmin=0.0, vmax=_positive_max(speed))
        fig.colorbar(im, ax=axes[r, 0], label=f"|v| (m/s), {window}", shrink=0.8)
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
    axes[0, 0].set_title(f"|v| (DIC, {window})")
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


def figure_direction_correlation(pressure_ds: xr.Dataset, dic_ds=None, analysis_ds=None, *,
                                 times=None, n_maps: int = 4) -> Figure:
    """Fig. G: C_dir maps of 1 ms increments (top) and the mean C_dir against time.

    The bottom panel shows the mean of every frame and, as in the paper, the means
    over the intervals in which the channel grows by 2.5 % of its final length
    (stored ``direction_correlation_interval_mean``), with the interval's extent.
    The maps need the DIC increments; without them only the time series is drawn.
    """
    if _analysis_var(analysis_ds, "direction_correlation_mean") is None:
        _require_dic(dic_ds, "Fig. G", ["u", "v"])
    rheo = _rheology(pressure_ds, dic_ds, analysis_ds, "Fig. G", "direction_correlation_mean")
    c = rheo["direction_correlation_mean"].dropna("time", how="all")
    maps = dic_ds is not None and all(v in dic_ds for v in ("u", "v"))
    fig = Figure(figsize=(10, 6.5 if maps else 3.5), constrained_layout=True)
    grid = fig.add_gridspec(2 if maps else 1, max(n_maps, 1), height_ratios=[1, 1.2] if maps else [1])
    if maps:
        _direction_maps(fig, grid, pressure_ds, dic_ds, times, n_maps)
    ax = fig.add_subplot(grid[-1, :])
    ax.plot(c["time"], c.values, "-", color="0.6", lw=0.8, label="per frame (1 ms)")
    if "direction_correlation_interval_mean" in rheo:
        iv = rheo[["interval_time", "interval_start", "interval_end",
                   "direction_correlation_interval_mean"]].dropna("growth_interval")
        mid = iv["interval_time"].values
        ax.errorbar(mid, iv["direction_correlation_interval_mean"].values,
                    xerr=[mid - iv["interval_start"].values, iv["interval_end"].values - mid],
                    fmt="o", ms=4, capsize=0, color="C0",
                    label=f"over {100 * float(rheo.attrs.get('growth_step', 0.025)):g} % channel growth")
    ax.axhline(1.0, color="0.6", lw=0.8)
    ax.set_ylim(-1.05, 1.05)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(r"$\langle C_{dir} \rangle$")
    ax.set_title(r"Direction correlation of $-\nabla P$ and $\vec u_g$ (eq:dotprod)")
    ax.legend(fontsize=8, loc="lower right")
    return fig


def _direction_maps(fig, grid, pressure_ds, dic_ds, times, n_maps: int) -> None:
    """Fig. G top: C_dir maps of n frames, where the 1 ms displacement exceeds 1/10 px."""
    from trackers.coupling import direction_correlation_map

    _check_pair(pressure_ds, dic_ds)
    threshold = _displacement_threshold(dic_ds)
    x, y = _subset_xy(dic_ds)
    t = dic_ds["time"].values
    axes = []
    for c, k in enumerate(_pick_times(t, n_maps, times)[:n_maps]):
        ax = fig.add_subplot(grid[0, c])
        c_map = direction_correlation_map(pressure_ds, dic_ds, int(k), threshold)
        im = ax.pcolormesh(x * CM, y * CM, c_map, shading="auto", cmap="RdYlGn", vmin=-1, vmax=1)
        ax.set_title(f"t = {t[k] * 1e3:.0f} ms", fontsize=9)
        ax.set_aspect("equal")
        ax.set_xlabel("x (cm)")
        axes.append(ax)
    axes[0].set_ylabel("y (cm)")
    fig.colorbar(im, ax=axes, label="$C_{dir}$", shrink=0.8)


def _displacement_threshold(dic_ds) -> float:
    """The paper's noise level: a tenth of the camera pixel [m] (70 µm at 0.7 mm/px)."""
    pixel = dic_ds.attrs.get("pixel_size_m", dic_ds.attrs.get("pixel_size"))
    return 0.1 * float(pixel) if pixel is not None else 70e-6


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
                fmt="o", ms=3, capsize=2, label=ALL_POINTS_LABEL)
    if math.isfinite(t_c):
        s = np.linspace(0, max(tt.max(), 1.0), 200)
        ref = np.where(s < 1, PAPER_ALPHA_BEFORE * s,
                       PAPER_ALPHA_AFTER[0] * np.exp(-PAPER_ALPHA_AFTER[1] * s))
        ax.plot(s, ref, "k--", lw=0.8, label="the paper's published α(t/t_c) (eq:alphafit)")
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
                fmt="o", ms=3, capsize=2, label=ALL_POINTS_LABEL)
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
    x, y = _subset_xy(dic_ds)
    fig = Figure(figsize=(7, 1.8 * len(rows) + 0.6), constrained_layout=True)
    axes = fig.subplots(len(rows), 2, squeeze=False)
    for r, k in enumerate(rows):
        for c, (name, label) in enumerate((("volumetric_rate", r"$\dot\epsilon_v$ (1/s)"),
                                           ("shear_rate", r"$\dot\gamma_{xy}$ (1/s)"))):
            data = dic_ds[name].isel(time=k).transpose(*subset_dims(dic_ds)).values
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


# --- Figs. frontA, frontB -----------------------------------------------------------
def _tips(pressure_ds, dic_ds, analysis_ds) -> tuple[np.ndarray, np.ndarray]:
    """x and y of the most advanced channel tip at every DIC frame [m]: the stored
    ones of the rheology file when they are on the same frames, else from the masks."""
    t = dic_ds["time"].values
    if analysis_ds is not None and "tip_x" in analysis_ds and "tip_y" in analysis_ds:
        stored = analysis_ds[["tip_x", "tip_y"]].dropna("time", how="all")
        if stored.sizes["time"] == t.size and np.allclose(stored["time"].values, t):
            return stored["tip_x"].values, stored["tip_y"].values
    from trackers.coupling import match_frames
    from trackers.patterns import channel_tip

    gx, gy = pressure_ds["x"].values, pressure_ds["y"].values
    width = float(pressure_ds.attrs.get("width", gy[-1] + 0.5 * (gy[1] - gy[0])))
    tips = np.zeros((t.size, 2))
    for k, j in enumerate(match_frames(pressure_ds["time"].values, t)):
        tip = channel_tip(pressure_ds["channel_mask"].isel(time=int(j)).transpose("y", "x")
                          .values.astype(bool), gx, gy) if "channel_mask" in pressure_ds else None
        tips[k] = (tip.x, tip.y) if tip is not None and tip.col >= 0 else (0.0, 0.5 * width)
    return tips[:, 0], tips[:, 1]


def _stages(t: np.ndarray, t_c: float) -> list[tuple[str, np.ndarray]]:
    if math.isfinite(t_c):
        return [(f"(a) before $t_c$ = {t_c * 1e3:.0f} ms", t < t_c),
                ("(b) after $t_c$", t >= t_c)]
    return [("whole run (the front never reached the outlet: no $t_c$)", np.ones(t.size, bool))]


def _growth_frames(tip_x: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Frames with a channel from 10 ms on (the paper sees no deformation in the first
    10 ms of injection); all frames with a channel in a shorter run."""
    channel = tip_x > 0
    later = channel & (t >= 10e-3)
    return later if later.any() else channel


def _width(pressure_ds) -> float:
    gy = pressure_ds["y"].values
    return float(pressure_ds.attrs.get("width", gy[-1] + 0.5 * (gy[1] - gy[0])))


def figure_velocity_profiles(pressure_ds: xr.Dataset, dic_ds=None, analysis_ds=None, *,
                             times=None, n_times: int = 5) -> Figure:
    """Fig. frontA: mean v_x against distance ahead of the most advanced channel tip.

    The velocity is averaged over the paper's 10 ms windows and over the central
    half of the width (:func:`trackers.coupling.velocity_profile_ahead`); (a) before
    and (b) after the compaction front reached the outlet, insets semi-logarithmic
    (the paper: roughly linear in (a), exponential in (b)).
    """
    dic_ds = _require_dic(dic_ds, "Fig. frontA", ["vx"])
    _check_pair(pressure_ds, dic_ds)
    from trackers.coupling import velocity_profile_ahead

    dic_ds, window = _windowed(dic_ds)
    tip_x, _ = _tips(pressure_ds, dic_ds, analysis_ds)
    t, (x, y) = dic_ds["time"].values, _subset_xy(dic_ds)
    vx = dic_ds["vx"].transpose("time", *subset_dims(dic_ds)).values
    stages = _stages(t, _compaction_time(dic_ds, analysis_ds))
    fig = Figure(figsize=(5.5 * len(stages), 4), constrained_layout=True)
    axes = fig.subplots(1, len(stages), squeeze=False)[0]
    growing = _growth_frames(tip_x, t)
    for ax, (title, sel) in zip(axes, stages):
        frames = np.flatnonzero(sel & growing)
        inset = ax.inset_axes([0.55, 0.55, 0.42, 0.4])
        for k in frames[_pick_times(t[frames], n_times, times)] if frames.size else []:
            dist, prof = velocity_profile_ahead(vx[k], x, y, tip_x[k], _width(pressure_ds))
            ax.plot(dist * CM, prof, label=f"{t[k] * 1e3:.0f} ms")
            inset.semilogy(dist * CM, np.where(prof > 0, prof, np.nan), lw=0.8)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("distance ahead of the tip (cm)")
        ax.set_ylabel(f"$v_x$ (m/s), {window}")
        inset.tick_params(labelsize=6)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="lower left")
    return fig


def figure_transverse_profiles(pressure_ds: xr.Dataset, dic_ds=None, analysis_ds=None, *,
                               times=None, n_times: int = 5) -> Figure:
    """Fig. frontB: mean v_y across the width in a band 1.5 cm ahead of the tip.

    The band is 2.5 cm thick along x (the paper's); velocities over 10 ms windows;
    open circles mark the tip's position across the width. Snapshots during channel
    growth (before t_c when the front reached the outlet).
    """
    dic_ds = _require_dic(dic_ds, "Fig. frontB", ["vy"])
    _check_pair(pressure_ds, dic_ds)
    from trackers.coupling import transverse_velocity_profile

    dic_ds, window = _windowed(dic_ds)
    tip_x, tip_y = _tips(pressure_ds, dic_ds, analysis_ds)
    t, (x, y) = dic_ds["time"].values, _subset_xy(dic_ds)
    vy = dic_ds["vy"].transpose("time", *subset_dims(dic_ds)).values
    frames = np.flatnonzero(_stages(t, _compaction_time(dic_ds, analysis_ds))[0][1]
                            & _growth_frames(tip_x, t))
    width = _width(pressure_ds)
    fig = Figure(figsize=(6, 4), constrained_layout=True)
    ax = fig.add_subplot()
    for k in frames[_pick_times(t[frames], n_times, times)] if frames.size else []:
        offset, prof = transverse_velocity_profile(vy[k], x, y, tip_x[k], width=width)
        line, = ax.plot(offset * CM, prof, label=f"{t[k] * 1e3:.0f} ms")
        at_tip = np.interp(tip_y[k] - 0.5 * width, offset, np.nan_to_num(prof))
        ax.plot((tip_y[k] - 0.5 * width) * CM, at_tip, "o", mfc="none", color=line.get_color())
    ax.axhline(0.0, color="0.6", lw=0.8)
    ax.set_xlabel("distance from the centre line y − W/2 (cm)")
    ax.set_ylabel(f"$v_y$ (m/s), {window}")
    ax.set_title("Transverse velocity 1.5 cm ahead of the tip (2.5 cm band)")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
    return fig


# --- Fig. J -------------------------------------------------------------------------
def _stick_slip_event(tip_x: np.ndarray, t: np.ndarray, t_c: float) -> tuple[int, str]:
    """The frame of the largest tip jump in the compacted stage (t >= t_c), and a note."""
    from trackers.patterns import tip_jumps

    start = t_c if math.isfinite(t_c) else None
    stage = "compacted stage" if start is not None else "whole run (no $t_c$)"
    events = tip_jumps(tip_x, t, start_time=start)
    if events.size:
        return int(events[0]), f"stick-slip event, {stage}"
    # none found: show the largest one-frame advance, and say that it is no event
    first = 0 if start is None else int(np.searchsorted(t, start))
    reach = np.fmax.accumulate(np.nan_to_num(tip_x, nan=-np.inf))[first:]
    step = np.diff(np.where(np.isfinite(reach), reach, 0.0))
    k = first + (int(np.argmax(step)) if step.size else 0)
    return min(k, t.size - 1), f"no tip jump of 3 mm in 5 ms, {stage}: largest tip advance"


def _subset_xy(dic_ds: xr.Dataset) -> tuple[np.ndarray, np.ndarray]:
    """Subset centres ``(x, y)`` [m] of a DIC dataset (``x_subset``, ``y_subset``)."""
    ydim, xdim = subset_dims(dic_ds)
    return dic_ds[xdim].values, dic_ds[ydim].values


def _increment_strains(dic_ds: xr.Dataset, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Volumetric and shear strain of frame k's 1 ms increment: stored, else computed."""
    frame = dic_ds.isel(time=k)
    if "volumetric_increment" in frame and "gamma_xy_increment" in frame:
        return (frame["volumetric_increment"].transpose(*subset_dims(frame)).values,
                frame["gamma_xy_increment"].transpose(*subset_dims(frame)).values)
    from trackers.strain import green_lagrange_strain

    strain = green_lagrange_strain(frame[["u", "v"]].transpose(*subset_dims(frame)))
    return strain["volumetric"].values, strain["gamma_xy"].values


def figure_stick_slip(pressure_ds: xr.Dataset, dic_ds=None, analysis_ds=None, *,
                      frame: int | None = None, half_size: float = 0.05) -> Figure:
    """Fig. J: a stick-slip event over the 6 surrounding 1 ms snapshots.

    The event is the largest sudden tip jump in the compacted stage
    (:func:`trackers.patterns.tip_jumps`, after t_c; the whole run without t_c), or
    ``frame`` (a DIC frame index). Rows: frames k−2 … k+3; columns: incremental
    volumetric strain ε_v, displacement magnitude |u_g| of the increment, shear
    strain γ_xy and C_dir, zoomed on ±``half_size`` [m] around the tip; the
    thumbnail on top shows where.
    """
    dic_ds = _require_dic(dic_ds, "Fig. J", ["u", "v"])
    _check_pair(pressure_ds, dic_ds)
    tip_x, tip_y = _tips(pressure_ds, dic_ds, analysis_ds)
    t = dic_ds["time"].values
    k, note = (int(frame), "chosen frame") if frame is not None else \
        _stick_slip_event(tip_x, t, _compaction_time(dic_ds, analysis_ds))
    frames = [j for j in range(k - 2, k + 4) if 0 <= j < t.size]
    x, y = _subset_xy(dic_ds)
    box = (np.abs(x - tip_x[k]) <= half_size, np.abs(y - tip_y[k]) <= half_size)
    fig = Figure(figsize=(11, 2.0 * len(frames) + 2.2), constrained_layout=True)
    grid = fig.add_gridspec(len(frames) + 1, 4, height_ratios=[1.4] + [1] * len(frames))
    _thumbnail(fig.add_subplot(grid[0, :]), pressure_ds, dic_ds, k, tip_x[k], tip_y[k], half_size)
    fig.axes[0].set_title(f"Fig. J: {note}, t = {t[k] * 1e3:.0f} ms (tip at "
                          f"x = {tip_x[k] * CM:.1f} cm)", fontsize=9)
    for r, j in enumerate(frames, start=1):
        _stick_slip_row(fig, grid, r, pressure_ds, dic_ds, j, box)
    return fig


def _thumbnail(ax, pressure_ds, dic_ds, k, tip_x, tip_y, half_size) -> None:
    from trackers.coupling import match_frames

    j = int(match_frames(pressure_ds["time"].values, dic_ds["time"].values[k:k + 1])[0])
    gx, gy = pressure_ds["x"].values, pressure_ds["y"].values
    mask = (pressure_ds["channel_mask"].isel(time=j).transpose("y", "x").values
            if "channel_mask" in pressure_ds else np.zeros((gy.size, gx.size)))
    ax.pcolormesh(gx * CM, gy * CM, mask, shading="auto", cmap="gray_r", vmin=0, vmax=1)
    ax.add_patch(Rectangle(((tip_x - half_size) * CM, (tip_y - half_size) * CM),
                           2 * half_size * CM, 2 * half_size * CM, fill=False, color="r", lw=1.2))
    ax.set_aspect("equal")
    ax.set_xlabel("x (cm)", fontsize=8)


def _stick_slip_row(fig, grid, r, pressure_ds, dic_ds, j, box) -> None:
    from trackers.coupling import direction_correlation_map

    cols, rows = box
    x, y = (c[i] * CM for c, i in zip(_subset_xy(dic_ds), (cols, rows)))
    vol, shear = _increment_strains(dic_ds, j)
    u = np.hypot(dic_ds["u"].isel(time=j).transpose(*subset_dims(dic_ds)).values,
                 dic_ds["v"].isel(time=j).transpose(*subset_dims(dic_ds)).values)
    c_dir = direction_correlation_map(pressure_ds, dic_ds, j, _displacement_threshold(dic_ds))
    panels = ((vol, r"$\epsilon_v$", "RdBu_r", True), (u * 1e6, r"$|\vec u_g|$ (µm)", "viridis", False),
              (shear, r"$\gamma_{xy}$", "RdBu_r", True), (c_dir, "$C_{dir}$", "RdYlGn", None))
    for c, (data, label, cmap, symmetric) in enumerate(panels):
        ax = fig.add_subplot(grid[r, c])
        part = data[np.ix_(rows, cols)]
        # the 98th percentile: single subsets at the channel edge would set the scale
        finite = np.abs(part[np.isfinite(part)])
        lim = float(np.percentile(finite, 98)) if finite.size and finite.max() > 0 else 1.0
        lo, hi = (-1, 1) if symmetric is None else ((-lim, lim) if symmetric else (0, lim))
        im = ax.pcolormesh(x, y, part, shading="auto", cmap=cmap, vmin=lo, vmax=hi)
        fig.colorbar(im, ax=ax, label=label, shrink=0.8)
        ax.set_aspect("equal")
        ax.tick_params(labelsize=6)
        if r == 1:
            ax.set_title(("volumetric strain", "displacement", "shear strain", "C_dir")[c],
                         fontsize=8)
        if c == 0:
            ax.set_ylabel(f"t = {dic_ds['time'].values[j] * 1e3:.0f} ms\ny (cm)", fontsize=8)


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
    "fig_frontA_velocity_profiles": (figure_velocity_profiles, True),
    "fig_frontB_transverse_profiles": (figure_transverse_profiles, True),
    "fig_J_stick_slip": (figure_stick_slip, True),
}


#: figures drawn from the DIC and its analyses alone (a scene without pressure)
WITHOUT_PRESSURE = ("fig_H_compaction_front", "fig_EF_strain_rates")


def save_all_figures(pressure_ds: xr.Dataset | None, dic_ds: xr.Dataset | None = None,
                     analysis_ds: xr.Dataset | None = None,
                     outdir: str | os.PathLike = ".", *, dpi: int = 120) -> dict[str, Path]:
    """Write every figure the data allow as PNG into ``outdir``.

    Figures that need DIC are skipped when ``dic_ds`` is None, and Fig. EF when
    the DIC data hold no strain rates; without ``pressure_ds`` (a DIC-only scene) only
    the figures of :data:`WITHOUT_PRESSURE` are drawn. The rheology and compaction
    analyses are computed once and shared between the figures.

    Returns
    -------
    dict
        Figure name -> path of the written PNG.
    """
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    shared = analysis_ds
    if dic_ds is not None and pressure_ds is not None:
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
        if (needs_dic and dic_ds is None) or (pressure_ds is None and name not in WITHOUT_PRESSURE):
            continue
        if func is figure_strain_rate_maps and not all(
                v in dic_ds for v in ("volumetric_rate", "shear_rate")):
            continue
        fig = func(pressure_ds, dic_ds, shared)
        path = outdir / f"{name}.png"
        fig.savefig(path, dpi=dpi)
        written[name] = path
    return written
