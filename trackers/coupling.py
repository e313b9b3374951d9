"""Coupling between pore pressure and bead motion: direction correlation and rheology.

* Direction correlation (paper eq:dotprod): ``C_dir = cos θ`` between the driving
  force ``−∇P`` and the bead displacement ``u_g``, evaluated only where
  ``|u_g|`` exceeds the noise level (paper: 70 µm, 1/10 px).
* Bingham fit (eq:alphafit, eq:Bingham): in the region ahead of the channel tip
  spanning the central half of the width, ``|v_g| = α |∇P| + c`` by least squares;
  the threshold gradient is ``∇P_c = −c/α`` and the Bingham viscosity
  ``μ_B = h² / α`` with the cell gap ``h``. The paper's ``∇P_c ≈ ∇P_c,min
  sqrt(t_c / t)`` (eq:thresh) is a description of the fitted thresholds over time.
  The velocities are averaged over 10 ms windows as in the paper (Figs. CD, frontC,
  :func:`windowed_velocity`). The paper says only "linear fits to the average
  velocity magnitude as function of pressure gradient"; which points enter is the
  project's reading: every point of the region (the *all-points fit*) or only the
  points moving faster than the DIC noise (the *mobilised-points fit*).
* Direction correlation averaged over the intervals in which the channel grows by
  2.5 % of its final length (paper Fig. G bottom, :func:`direction_correlation_by_growth`).
* Velocity profiles ahead of the tip (paper Figs. frontA, frontB).

Pressure fields come on the py-pde grid (layout ``[x, y]``, cell centres in
metres); DIC data on their own points (layout ``[y, x]``, metres). SI throughout:
α in m²/(Pa·s), ∇P_c in Pa/m, μ_B in Pa·s, velocities in m/s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import xarray as xr
from scipy.interpolate import RegularGridInterpolator

from pde_granular.io.schema import subset_dims
from pde_granular.validation import check_positive
from pde_granular.analysis.profiles import pressure_gradient

from .patterns import channel_length, channel_tip

__all__ = [
    "direction_correlation",
    "mean_direction_correlation",
    "growth_intervals",
    "direction_correlation_by_growth",
    "PAPER_VELOCITY_WINDOW",
    "velocity_window_frames",
    "windowed_velocity",
    "interpolate_to_points",
    "BinghamFit",
    "bingham_fit",
    "front_region",
    "velocity_profile_ahead",
    "transverse_velocity_profile",
    "match_frames",
    "check_same_domain",
    "speed_noise_floor",
    "rheology_from_datasets",
    "rheology_dataset",
    "gradient_at_points",
    "direction_correlation_map",
]

#: a resting point's speed exceeds this many noise standard deviations with
#: probability exp(-k²/2) = 4e-6 (Rayleigh tail of two Gaussian components)
NOISE_FLOOR_FACTOR = 5.0

#: paper's noise level of the displacement: one tenth of a 0.7 mm pixel [m]
DISPLACEMENT_THRESHOLD = 70e-6

#: the paper's averaging window of the granular velocity (Figs. CD, frontA, frontC) [s]
PAPER_VELOCITY_WINDOW = 10e-3

#: the paper's step of channel growth for the averaged C_dir (Fig. G bottom), as a
#: fraction of the final channel length
PAPER_GROWTH_STEP = 0.025

#: which points each stored fit uses (the paper does not say; see the module notes)
FIT_ALL_POINTS = ("all-points fit: every DIC point of the region ahead of the tip over "
                  "the central half of the width (the project's reading of the paper's "
                  "'linear fits to the average velocity magnitude')")
FIT_MOBILISED = ("mobilised-points fit: the points of the same region faster than five "
                 "times the DIC velocity noise of the resting points")


def direction_correlation(grad_x, grad_y, u, v, threshold: float = DISPLACEMENT_THRESHOLD):
    """Direction correlation ``C_dir = (−∇P · u) / (|∇P| |u|)`` (paper eq:dotprod).

    Parameters
    ----------
    grad_x, grad_y : array_like
        Pressure gradient components [Pa/m] at the displacement points.
    u, v : array_like
        Displacement components [m] (same shape; broadcast).
    threshold : float
        Only points with ``|u| > threshold`` [m] are evaluated (paper: 70 µm).

    Returns
    -------
    numpy.ndarray
        ``cos θ`` in [−1, 1]; NaN where ``|u|`` is at or below the threshold, where
        the gradient vanishes, or where an input is NaN.

    Examples
    --------
    Beads moved 1 mm down the gradient, 1 mm up it, and 10 µm (below the threshold):

    >>> direction_correlation([1.0, 1.0, 1.0], [0.0, 0.0, 0.0], [-1e-3, 1e-3, -1e-5], [0.0, 0.0, 0.0])
    array([ 1., -1., nan])
    """
    gx, gy, u, v = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (grad_x, grad_y, u, v)))
    threshold = check_positive("threshold", threshold, allow_zero=True)
    norm_u = np.hypot(u, v)
    norm_g = np.hypot(gx, gy)
    valid = (norm_u > threshold) & (norm_g > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        c = -(gx * u + gy * v) / (norm_g * norm_u)
    return np.where(valid, np.clip(c, -1.0, 1.0), np.nan)


def mean_direction_correlation(c_dir) -> tuple[float, int]:
    """Mean of a ``C_dir`` map over its evaluated points, and their number."""
    c = np.asarray(c_dir, dtype=float)
    n = int(np.isfinite(c).sum())
    return (float(np.nanmean(c)) if n else float("nan")), n


def growth_intervals(channel_length, fraction: float = PAPER_GROWTH_STEP) -> np.ndarray:
    """Index of the growth interval of every frame (paper Fig. G bottom).

    An interval holds the frames in which the channel length lies between ``k ΔL``
    and ``(k + 1) ΔL`` with ``ΔL = fraction · L_final``; the frames at the final
    length join the last interval, so there are at most ``ceil(1 / fraction)``.

    Parameters
    ----------
    channel_length : array_like
        Channel length per frame [m], in time order; NaN counts as no channel. A
        length that drops (segmentation noise) keeps its running maximum, since a
        channel does not close again in this experiment.
    fraction : float
        Growth step as a fraction of the final length (paper: 2.5 %).

    Returns
    -------
    numpy.ndarray of int
        Interval index per frame, non-decreasing; intervals without frames (a jump
        of more than ``ΔL`` in one frame) are skipped, not renumbered. All 0 when
        the channel never grows.

    Examples
    --------
    >>> growth_intervals([0.0, 0.1, 0.2, 0.25, 0.4, 0.4], fraction=0.25)
    array([0, 1, 2, 2, 3, 3])
    """
    length = np.fmax.accumulate(np.nan_to_num(np.asarray(channel_length, dtype=float), nan=0.0))
    if not 0 < fraction <= 1:
        raise ValueError(f"`fraction` must lie in (0, 1], got {fraction}")
    if length.size == 0 or length[-1] <= 0:
        return np.zeros(length.size, dtype=int)
    n = int(math.ceil(1.0 / fraction - 1e-9))
    # the small relative tolerance keeps exact multiples of ΔL in the upper interval
    index = np.floor(length / (fraction * length[-1]) * (1 + 1e-12)).astype(int)
    return np.clip(index, 0, n - 1)


def direction_correlation_by_growth(times, c_mean, c_count, channel_length,
                                    fraction: float = PAPER_GROWTH_STEP) -> xr.Dataset:
    """Mean ``C_dir`` over the intervals of 2.5 % channel growth (paper Fig. G bottom).

    The paper plots "the average C_dir (taken over the zones where |u_g| is larger
    than one tenth of the pixel size) as function of time calculated for intervals
    where the channel length grows by 2.5 % increments of the final channel length".
    Here the 1 ms maps of the frames of one interval (:func:`growth_intervals`) are
    pooled: the interval mean weights every frame by its number of evaluated points.

    Parameters
    ----------
    times : array_like
        Frame times [s].
    c_mean, c_count : array_like
        Mean ``C_dir`` per frame (NaN without points) and its number of points.
    channel_length : array_like
        Channel length per frame [m].
    fraction : float
        Growth step, fraction of the final length.

    Returns
    -------
    xarray.Dataset
        On ``growth_interval``: ``interval_time`` (s, midpoint of the interval's first
        and last frame), ``interval_start``, ``interval_end`` (s),
        ``interval_channel_length`` (m, at the interval's last frame),
        ``direction_correlation_interval_mean`` (1) and
        ``direction_correlation_interval_points`` (1); attribute ``growth_step``.

    Examples
    --------
    Lengths 0.1, 0.2, 0.3 m in steps of half the final length: the first frame alone,
    then the other two pooled, (0 · 10 + 0.5 · 30) / 40:

    >>> out = direction_correlation_by_growth([1e-3, 2e-3, 3e-3], [1.0, 0.0, 0.5],
    ...                                       [10, 10, 30], [0.1, 0.2, 0.3], fraction=0.5)
    >>> out["direction_correlation_interval_mean"].values.round(3).tolist()
    [1.0, 0.375]
    """
    times = np.asarray(times, dtype=float)
    c_mean = np.asarray(c_mean, dtype=float)
    c_count = np.asarray(c_count, dtype=float)
    if not times.shape == c_mean.shape == c_count.shape == np.shape(channel_length):
        raise ValueError("`times`, `c_mean`, `c_count` and `channel_length` must have one "
                         "entry per frame")
    index = growth_intervals(channel_length, fraction)
    length = np.fmax.accumulate(np.nan_to_num(np.asarray(channel_length, float), nan=0.0))
    weight = np.where(np.isfinite(c_mean), c_count, 0.0)
    labels = np.unique(index)
    rows = []
    for k in labels:
        sel = index == k
        points = weight[sel].sum()
        mean = float((np.nan_to_num(c_mean[sel]) * weight[sel]).sum() / points) if points else math.nan
        t = times[sel]
        rows.append((0.5 * (t[0] + t[-1]), t[0], t[-1], length[sel][-1], mean, points))
    cols = np.array(rows, dtype=float).reshape(-1, 6).T
    dim = "growth_interval"
    meta = [("interval_time", "s", "midpoint of the growth interval"),
            ("interval_start", "s", "time of the interval's first frame"),
            ("interval_end", "s", "time of the interval's last frame"),
            ("interval_channel_length", "m", "channel length at the interval's last frame"),
            ("direction_correlation_interval_mean", "1",
             "mean cos angle between -grad P and displacement over the growth interval"),
            ("direction_correlation_interval_points", "1",
             "points with displacement above the threshold in the interval")]
    data = {name: (dim, values, {"units": units, "long_name": long_name})
            for (name, units, long_name), values in zip(meta, cols)}
    data["direction_correlation_interval_points"] = (
        dim, cols[5].astype(np.int64), data["direction_correlation_interval_points"][2])
    return xr.Dataset(data, coords={dim: (dim, labels.astype(np.int64), {
        "units": "1", "long_name": f"channel growth interval of {fraction:g} of the final length"})},
        attrs={"growth_step": fraction})


def _frame_interval(dic_ds: xr.Dataset) -> float:
    """Time between DIC frames [s]: the file's attribute, else the smallest time step."""
    for key in ("frame_interval_s", "frame_interval"):
        if key in dic_ds.attrs:
            return check_positive(key, float(dic_ds.attrs[key]))
    t = np.asarray(dic_ds["time"], dtype=float)
    return float(np.min(np.diff(t))) if t.size > 1 else 1e-3


def velocity_window_frames(dic_ds: xr.Dataset, window: int | None = None) -> int:
    """Frames per velocity window: ``window``, or the paper's 10 ms in DIC frames.

    >>> ds = xr.Dataset(coords={"time": np.arange(1, 30) * 1e-3})
    >>> velocity_window_frames(ds), velocity_window_frames(ds, 1)
    (10, 1)
    """
    if window is None:
        return max(1, int(round(PAPER_VELOCITY_WINDOW / _frame_interval(dic_ds))))
    if int(window) != window or window < 1:
        raise ValueError(f"`window` must be a whole number of frames >= 1, got {window}")
    return int(window)


def windowed_velocity(dic_ds: xr.Dataset, window: int | None = None) -> xr.Dataset:
    """``vx``, ``vy`` averaged over windows of ``window`` frames centred on each frame.

    The paper fits and maps the velocity "during 10 ms time windows" (Figs. CD,
    frontA, frontC): the displacement over the window divided by its duration. The
    velocity of DIC frame j is the increment over ``(t_{j−1}, t_j]``, so the window
    of frame k takes frames ``k − ⌊(w−1)/2⌋ … k − ⌊(w−1)/2⌋ + w − 1``: for an even
    ``w`` (10 ms at 1 ms frames) it spans exactly ``[t_k − w Δt/2, t_k + w Δt/2]``,
    centred on the pressure record at ``t_k``; for an odd ``w`` it is centred half a
    frame earlier. Windows are shortened at the ends of the run, and each point
    averages its finite values only (a point that enters the channel stops counting).

    Parameters
    ----------
    dic_ds : xarray.Dataset
        DIC file with ``vx``, ``vy`` [m/s] on consecutive frames (dim ``time``).
    window : int, optional
        Frames per window; default the paper's 10 ms (:func:`velocity_window_frames`).

    Returns
    -------
    xarray.Dataset
        A copy with the averaged ``vx``, ``vy`` and the attributes
        ``velocity_window_frames`` and ``velocity_window_s``. A dataset already
        averaged over the same window is returned unchanged; over another, an error.

    Raises
    ------
    ValueError
        When the frames are not consecutive (e.g. only every n-th frame kept): the
        window must be taken before frames are selected.
    """
    done = dic_ds.attrs.get("velocity_window_frames")
    if done is not None:
        if window is not None and int(done) != int(window):
            raise ValueError(f"the velocities are already averaged over {done} frames, "
                             f"not the {window} asked for")
        return dic_ds
    w = velocity_window_frames(dic_ds, window)
    dt = _frame_interval(dic_ds)
    t = np.asarray(dic_ds["time"], dtype=float)
    if w > 1 and t.size > 1 and np.max(np.diff(t)) > 1.5 * dt:
        raise ValueError(
            f"the DIC frames are not consecutive (steps up to {np.max(np.diff(t)):g} s at a "
            f"frame interval of {dt:g} s); average the velocities over the full DIC file "
            "before selecting frames")
    out = dic_ds.copy()
    start = np.arange(t.size) - (w - 1) // 2
    lo, hi = np.clip(start, 0, t.size), np.clip(start + w, 0, t.size)
    for key in ("vx", "vy"):
        da = dic_ds[key].transpose("time", ...)
        values = np.asarray(da.values, dtype=float)
        flat = values.reshape(t.size, -1)
        mean = np.empty_like(flat)
        # running sums over blocks of points: a paper-scale file holds 1000 frames of
        # 5e4 points, and the sums of all of them at once would triple the memory
        block = max(1, int(2e6 // max(t.size, 1)))
        for a in range(0, flat.shape[1], block):
            part = flat[:, a:a + block]
            finite = np.isfinite(part)
            zero = np.zeros((1, part.shape[1]))
            csum = np.concatenate([zero, np.cumsum(np.where(finite, part, 0.0), axis=0)])
            ccount = np.concatenate([zero, np.cumsum(finite, axis=0)])
            total, count = csum[hi] - csum[lo], ccount[hi] - ccount[lo]
            with np.errstate(invalid="ignore", divide="ignore"):
                mean[:, a:a + block] = np.where(count > 0, total / np.maximum(count, 1), np.nan)
        mean = mean.reshape(values.shape)
        attrs = dict(da.attrs)
        attrs["long_name"] = attrs.get("long_name", key) + f", mean over {w} frames"
        out[key] = (da.dims, mean, attrs)
    out.attrs.update(velocity_window_frames=w, velocity_window_s=w * dt)
    return out


def interpolate_to_points(values, grid_x, grid_y, x, y) -> np.ndarray:
    """Bilinear interpolation of a grid field onto DIC points.

    Parameters
    ----------
    values : array_like, shape (nx, ny)
        Field on the PDE grid in py-pde's ``[x, y]`` layout (e.g. ∂P/∂x [Pa/m]).
    grid_x, grid_y : array_like
        Cell-centre coordinates of the grid [m], increasing.
    x, y : array_like
        1-D coordinates of the DIC points [m]; the result is on their mesh.

    Returns
    -------
    numpy.ndarray, shape (len(y), len(x))
        Interpolated values in the image layout ``[y, x]``. Points between the
        outermost cell centres and the domain faces (half a cell) are extrapolated
        linearly; points outside the domain ``[x0 − dx/2, x1 + dx/2]`` are NaN.
    """
    vals = np.asarray(values, dtype=float)
    gx = np.asarray(grid_x, dtype=float)
    gy = np.asarray(grid_y, dtype=float)
    if vals.shape != (gx.size, gy.size):
        raise ValueError(
            f"`values` must have the grid shape (len(grid_x), len(grid_y)) = "
            f"{(gx.size, gy.size)} in the [x, y] layout, got {vals.shape}"
        )
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if x.ndim != 1 or y.ndim != 1:
        raise ValueError("`x` and `y` must be 1-D coordinate arrays of the DIC points")
    interp = RegularGridInterpolator((gx, gy), vals, bounds_error=False, fill_value=None)
    yy, xx = np.meshgrid(y, x, indexing="ij")
    out = interp(np.stack([xx.ravel(), yy.ravel()], axis=-1)).reshape(yy.shape)
    hx = 0.5 * (gx[1] - gx[0]) if gx.size > 1 else 0.0
    hy = 0.5 * (gy[1] - gy[0]) if gy.size > 1 else 0.0
    eps = 1e-9 * max(abs(gx[-1]), abs(gy[-1]), 1e-300)
    outside = (
        (xx < gx[0] - hx - eps) | (xx > gx[-1] + hx + eps)
        | (yy < gy[0] - hy - eps) | (yy > gy[-1] + hy + eps)
    )
    out[outside] = np.nan
    return out


@dataclass(frozen=True)
class BinghamFit:
    """Least-squares fit ``|v| = α |∇P| + c`` and the derived Bingham parameters.

    Attributes
    ----------
    alpha, alpha_error : float
        Slope α [m²/(Pa·s)] and its standard error.
    intercept, intercept_error : float
        Intercept c [m/s] and its standard error.
    covariance : float
        Covariance of α and c [m³/(Pa·s²)].
    threshold_gradient, threshold_gradient_error : float
        ``∇P_c = −c/α`` [Pa/m] (paper eq:alphafit rewritten) and its propagated error.
    viscosity, viscosity_error : float
        Bingham viscosity ``μ_B = h²/α`` [Pa·s] (eq:Bingham) and its error.
    residual_std : float
        Standard deviation of the residuals [m/s] (noise estimate).
    n_points : int
        Number of points fitted.
    """

    alpha: float
    alpha_error: float
    intercept: float
    intercept_error: float
    covariance: float
    threshold_gradient: float
    threshold_gradient_error: float
    viscosity: float
    viscosity_error: float
    residual_std: float
    n_points: int

    @classmethod
    def empty(cls, n_points: int = 0) -> BinghamFit:
        nan = float("nan")
        return cls(nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, n_points)


def bingham_fit(gradient_magnitude, speed, gap: float = 1e-3) -> BinghamFit:
    """Fit ``|v_g| = α |∇P| + c`` (eq:alphafit) and derive ∇P_c and μ_B (eq:Bingham).

    Parameters
    ----------
    gradient_magnitude : array_like
        ``|∇P|`` [Pa/m] at the fitted points.
    speed : array_like
        ``|v_g|`` [m/s] at the same points. Pairs with a NaN are dropped.
    gap : float
        Cell gap h [m] (paper: 1 mm).

    Returns
    -------
    BinghamFit
        Ordinary least squares; the standard errors come from the residual variance
        ``σ² = RSS / (n − 2)`` and ``σ² (AᵀA)⁻¹``; those of ``∇P_c = −c/α`` and
        ``μ_B = h²/α`` by first-order propagation including the α–c covariance.
        All NaN when fewer than 3 points remain or ``|∇P|`` does not vary.

    Examples
    --------
    >>> grad = np.linspace(1e5, 1e6, 50)                  # |∇P| [Pa/m]
    >>> fit = bingham_fit(grad, 2e-7 * (grad - 5e4))      # α = 2e-7, ∇P_c = 50 kPa/m
    >>> round(fit.alpha, 12), round(fit.threshold_gradient, 3), round(fit.viscosity, 6)
    (2e-07, 50000.0, 5.0)
    """
    g = np.asarray(gradient_magnitude, dtype=float).ravel()
    s = np.asarray(speed, dtype=float).ravel()
    if g.shape != s.shape:
        raise ValueError(
            f"`gradient_magnitude` and `speed` must have the same size, got {g.size} "
            f"and {s.size}"
        )
    gap = check_positive("gap", gap)
    ok = np.isfinite(g) & np.isfinite(s)
    g, s = g[ok], s[ok]
    n = g.size
    if n < 3 or np.ptp(g) == 0:
        return BinghamFit.empty(n)
    # centre and scale |∇P| for a well-conditioned normal matrix (|∇P| ~ 1e5 Pa/m)
    g0, gs = g.mean(), g.std()
    z = (g - g0) / gs
    design = np.column_stack([z, np.ones_like(z)])
    coef, *_ = np.linalg.lstsq(design, s, rcond=None)
    resid = s - design @ coef
    sigma2 = float(resid @ resid) / (n - 2)
    cov_z = sigma2 * np.linalg.inv(design.T @ design)
    # back to (α, c): α = a/gs, c = b − a g0/gs
    jac = np.array([[1.0 / gs, 0.0], [-g0 / gs, 1.0]])
    cov = jac @ cov_z @ jac.T
    alpha = coef[0] / gs
    c = coef[1] - coef[0] * g0 / gs
    var_a, var_c, cov_ac = cov[0, 0], cov[1, 1], cov[0, 1]
    thr = -c / alpha
    d_a, d_c = c / alpha**2, -1.0 / alpha
    var_thr = d_a**2 * var_a + d_c**2 * var_c + 2 * d_a * d_c * cov_ac
    visc = gap**2 / alpha
    visc_err = gap**2 / alpha**2 * math.sqrt(var_a)
    return BinghamFit(
        alpha=float(alpha),
        alpha_error=float(math.sqrt(var_a)),
        intercept=float(c),
        intercept_error=float(math.sqrt(var_c)),
        covariance=float(cov_ac),
        threshold_gradient=float(thr),
        threshold_gradient_error=float(math.sqrt(max(var_thr, 0.0))),
        viscosity=float(visc),
        viscosity_error=float(abs(visc_err)),
        residual_std=float(math.sqrt(sigma2)),
        n_points=int(n),
    )


def _centre_and_width(y: np.ndarray, width: float | None) -> tuple[float, float]:
    if width is None:
        dy = y[1] - y[0] if y.size > 1 else 0.0
        return 0.5 * (y[0] + y[-1]), float(y[-1] - y[0] + dy)
    width = check_positive("width", width)
    return 0.5 * width, width


def front_region(x, y, tip_x: float, width: float | None = None,
                 fraction: float = 0.5) -> np.ndarray:
    """Region ahead of the channel tip spanning the central part of the width.

    Parameters
    ----------
    x, y : array_like
        1-D coordinates of the points [m].
    tip_x : float
        Position of the channel tip [m].
    width : float, optional
        Cell width [m] (centre line at ``width/2``); default from the extent of y.
    fraction : float
        Fraction of the width kept around the centre line (paper: one half).

    Returns
    -------
    numpy.ndarray of bool, shape (len(y), len(x))
        True where ``x > tip_x`` and ``|y − centre| <= fraction · width / 2``.
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if not 0 < fraction <= 1:
        raise ValueError(f"`fraction` must lie in (0, 1], got {fraction}")
    centre, w = _centre_and_width(y, width)
    rows = np.abs(y - centre) <= 0.5 * fraction * w + 1e-12 * w
    cols = x > tip_x
    return rows[:, None] & cols[None, :]


def velocity_profile_ahead(vx, x, y, tip_x: float, width: float | None = None,
                           fraction: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Mean ``v_x`` against distance ahead of the tip (paper Fig. frontA).

    Parameters
    ----------
    vx : array_like, shape (len(y), len(x))
        Velocity along the flow [m/s], image layout ``[y, x]``.
    x, y, tip_x, width, fraction
        As in :func:`front_region`.

    Returns
    -------
    distance : numpy.ndarray
        ``x − tip_x`` [m] of the columns ahead of the tip.
    profile : numpy.ndarray
        Mean of ``v_x`` [m/s] over the central part of the width (NaN ignored).
    """
    vx = np.asarray(vx, dtype=float)
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if vx.shape != (y.size, x.size):
        raise ValueError(f"`vx` must have shape (len(y), len(x)) = {(y.size, x.size)}, got {vx.shape}")
    region = front_region(x, y, tip_x, width, fraction)
    rows = region.any(axis=1)
    cols = x > tip_x
    block = vx[np.ix_(rows, cols)]
    with np.errstate(invalid="ignore"):
        counts = np.isfinite(block).sum(axis=0)
        profile = np.where(counts > 0, np.nansum(block, axis=0) / np.maximum(counts, 1), np.nan)
    return x[cols] - tip_x, profile


def transverse_velocity_profile(vy, x, y, tip_x: float, distance: float = 0.015,
                                thickness: float = 0.025, width: float | None = None
                                ) -> tuple[np.ndarray, np.ndarray]:
    """Mean ``v_y`` across the width in a band ahead of the tip (paper Fig. frontB).

    Parameters
    ----------
    vy : array_like, shape (len(y), len(x))
        Velocity across the flow [m/s], image layout ``[y, x]``.
    x, y : array_like
        1-D coordinates [m].
    tip_x : float
        Position of the channel tip [m].
    distance : float
        Distance of the band centre ahead of the tip [m] (paper: 1.5 cm).
    thickness : float
        Extent of the band along x [m] (paper: 2.5 cm).
    width : float, optional
        Cell width [m]; default from the extent of y.

    Returns
    -------
    offset : numpy.ndarray
        ``y − centre`` [m], distance from the centre line.
    profile : numpy.ndarray
        Mean of ``v_y`` [m/s] over the band (NaN where the band holds no data).
    """
    vy = np.asarray(vy, dtype=float)
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if vy.shape != (y.size, x.size):
        raise ValueError(f"`vy` must have shape (len(y), len(x)) = {(y.size, x.size)}, got {vy.shape}")
    check_positive("distance", distance, allow_zero=True)
    check_positive("thickness", thickness)
    centre, _ = _centre_and_width(y, width)
    cols = np.abs(x - (tip_x + distance)) <= 0.5 * thickness
    block = vy[:, cols]
    counts = np.isfinite(block).sum(axis=1)
    with np.errstate(invalid="ignore"):
        profile = np.where(counts > 0, np.nansum(block, axis=1) / np.maximum(counts, 1), np.nan)
    return y - centre, profile


def _uniform_step(coord: np.ndarray, name: str) -> float:
    steps = np.diff(coord)
    if coord.size < 2 or np.any(steps <= 0) or np.ptp(steps) > 1e-6 * steps.mean():
        raise ValueError(f"coordinate `{name}` must be uniformly increasing with 2+ points")
    return float(steps.mean())


def match_frames(pressure_times, image_times, *, rtol: float = 1e-6) -> np.ndarray:
    """Index of the pressure frame at each image time; clear error when one is missing.

    A time matches when it differs by less than ``rtol`` times the pressure frame
    interval (or 1e-9 s with a single frame).
    """
    pt = np.asarray(pressure_times, dtype=float)
    it = np.asarray(image_times, dtype=float)
    if pt.size == 0:
        raise ValueError("the pressure dataset has no frames")
    step = np.min(np.diff(pt)) if pt.size > 1 else 1e-3
    tol = max(rtol * step, 1e-12)
    idx = np.clip(np.searchsorted(pt, it), 0, pt.size - 1)
    lower = np.clip(idx - 1, 0, pt.size - 1)
    best = np.where(np.abs(pt[lower] - it) < np.abs(pt[idx] - it), lower, idx)
    bad = np.abs(pt[best] - it) > tol
    if np.any(bad):
        missing = it[bad][:5]
        raise ValueError(
            f"mismatched times: {int(bad.sum())} image frame(s) have no pressure frame at "
            f"the same time (first: {missing.tolist()} s; pressure times span "
            f"[{pt[0]}, {pt[-1]}] s, step {step} s); store the pressure at every image frame"
        )
    return best


def check_same_domain(pressure_ds: xr.Dataset, image_ds: xr.Dataset) -> None:
    """Raise when the image points do not lie inside the pressure grid's domain."""
    px = np.asarray(pressure_ds["x"], dtype=float)
    py = np.asarray(pressure_ds["y"], dtype=float)
    dx, dy = _uniform_step(px, "x"), _uniform_step(py, "y")
    length = float(pressure_ds.attrs.get("length", px[-1] + 0.5 * dx))
    width = float(pressure_ds.attrs.get("width", py[-1] + 0.5 * dy))
    iydim, ixdim = subset_dims(image_ds)
    ix = np.asarray(image_ds[ixdim], dtype=float)
    iy = np.asarray(image_ds[iydim], dtype=float)
    tol = 1e-6 * max(length, width)
    if ix.min() < -tol or ix.max() > length + tol or iy.min() < -tol or iy.max() > width + tol:
        raise ValueError(
            "mismatched grids: the image points span x in "
            f"[{ix.min():.4g}, {ix.max():.4g}] and y in [{iy.min():.4g}, {iy.max():.4g}], "
            f"outside the pressure domain [0, {length}] x [0, {width}] m; image "
            "coordinates must be metres in the cell frame (not pixels)"
        )


def speed_noise_floor(dic_ds: xr.Dataset, threshold: float = DISPLACEMENT_THRESHOLD) -> float:
    """Standard deviation of the DIC velocity noise, from the points at rest [m/s].

    Points whose total displacement stays below ``threshold`` have not moved (the
    compacted zone of appendix A2 is their complement), so their velocity is noise.
    The estimate is the normalised median absolute deviation of ``vx`` and ``vy``
    pooled over those points and all frames, which ignores the few points at the
    edge of the zone that do move.

    Parameters
    ----------
    dic_ds : xarray.Dataset
        DIC file with ``vx``, ``vy`` [m/s] and ``u_total``, ``v_total`` [m].
    threshold : float
        Total displacement below which a point is at rest [m] (paper: 70 µm).

    Returns
    -------
    float
        Noise standard deviation of one velocity component [m/s].
    """
    threshold = check_positive("threshold", threshold)
    missing = [v for v in ("vx", "vy", "u_total", "v_total") if v not in dic_ds]
    if missing:
        raise KeyError(f"speed_noise_floor needs {missing} in the DIC data; found {sorted(dic_ds.data_vars)}")
    rest = np.hypot(dic_ds["u_total"].values, dic_ds["v_total"].values) < threshold
    vx, vy = dic_ds["vx"].values, dic_ds["vy"].values
    rest &= np.isfinite(vx) & np.isfinite(vy)
    if rest.sum() < 100:
        raise ValueError(
            f"only {int(rest.sum())} DIC points stay below the displacement threshold "
            f"{threshold:g} m, too few to estimate the velocity noise; pass a "
            "`min_speed` in m/s instead"
        )
    values = np.concatenate([vx[rest], vy[rest]])
    return float(1.4826 * np.median(np.abs(values - np.median(values))))


def rheology_from_datasets(
    pressure_ds: xr.Dataset,
    dic_ds: xr.Dataset,
    *,
    gap: float | None = None,
    threshold: float = DISPLACEMENT_THRESHOLD,
    fraction: float = 0.5,
    use_laplace: bool = False,
    compaction_time: float | None = None,
    window: int | None = None,
    min_speed: float | str | None = None,
    growth_step: float = PAPER_GROWTH_STEP,
) -> xr.Dataset:
    """Bingham fits and direction correlation for every DIC frame of a run.

    Per DIC frame at time t: ``∇P`` of the pressure frame at the same t (channel
    cells excluded), interpolated onto the DIC points; the channel tip from the
    stored ``channel_mask`` (the inlet x = 0 without one); the Bingham fit of
    ``|v| = sqrt(vx² + vy²)`` against ``|∇P|`` in the region ahead of the tip over
    the central ``fraction`` of the width; and ``C_dir`` between ``−∇P`` and the
    incremental displacement ``(u, v)`` where it exceeds ``threshold``.

    Parameters
    ----------
    pressure_ds : xarray.Dataset
        Pressure file (``pressure`` on ``time, x, y``; attributes ``p_in``, optional
        ``p_out``, ``length``, ``width``, ``gap``).
    dic_ds : xarray.Dataset
        DIC file (``u``, ``v`` [m], ``vx``, ``vy`` [m/s] on ``time, y, x`` in m).
    gap : float, optional
        Cell gap h [m]; default the file's ``gap`` attribute, else 1 mm.
    threshold : float
        Displacement noise level for ``C_dir`` [m].
    fraction : float
        Fraction of the width used for the fit (paper: 0.5).
    use_laplace : bool
        Use ``laplace_pressure`` instead of the diffusing ``pressure``.
    compaction_time : float, optional
        ``t_c`` [s]; stored as attribute and used for ``t_over_tc``.
    window : int, optional
        Number of consecutive DIC frames over which the velocities are averaged
        before the fit (:func:`windowed_velocity`); default the paper's 10 ms
        (``window=10`` at 1 ms frames, Figs. CD and frontC); ``window=1`` fits the
        1 ms velocities. A DIC dataset already averaged (attribute
        ``velocity_window_frames``) is used as it is. The displacement for ``C_dir``
        stays the frame's own 1 ms increment (paper Fig. G).
    min_speed : float or "noise", optional
        Fit only points moving faster than this [m/s], i.e. the mobilised part of the
        region. Below the threshold the beads rest whatever ``|∇P|`` is, and such
        points flatten the fitted line; without it (the default) every point of the
        region enters (the all-points fit). ``"noise"`` takes five times the noise of
        the averaged velocity at the points at rest (:func:`speed_noise_floor`),
        above which a resting point is found with probability 4e-6.
    growth_step : float
        Channel growth per ``C_dir`` interval, fraction of the final length (paper
        Fig. G: 2.5 %), see :func:`direction_correlation_by_growth`.

    Returns
    -------
    xarray.Dataset
        On ``time``: ``alpha`` (m2 Pa-1 s-1), ``alpha_error``, ``intercept`` (m s-1),
        ``intercept_error``, ``threshold_gradient`` (Pa m-1),
        ``threshold_gradient_error``, ``bingham_viscosity`` (Pa s),
        ``bingham_viscosity_error``, ``fit_points`` (1), ``tip_x``, ``tip_y`` (m),
        ``direction_correlation_mean`` (1), ``direction_correlation_points`` (1),
        ``channel_length`` (m), with ``compaction_time`` ``t_over_tc`` (1), and on
        ``growth_interval`` the interval means of ``C_dir``
        (:func:`direction_correlation_by_growth`).
    """
    if isinstance(min_speed, str) and min_speed != "noise":
        raise ValueError(f"`min_speed` must be a speed in m/s, 'noise' or None, got {min_speed!r}")
    name = "laplace_pressure" if use_laplace else "pressure"
    if name not in pressure_ds:
        raise KeyError(f"the pressure dataset has no `{name}`; found {sorted(pressure_ds.data_vars)}")
    for var in ("u", "v", "vx", "vy"):
        if var not in dic_ds:
            raise KeyError(f"the DIC dataset has no `{var}`; found {sorted(dic_ds.data_vars)}")
    if "p_in" not in pressure_ds.attrs:
        raise KeyError("the pressure dataset lacks the global attribute `p_in` (Pa)")
    check_same_domain(pressure_ds, dic_ds)
    p_times = np.asarray(pressure_ds["time"], dtype=float)
    d_times = np.asarray(dic_ds["time"], dtype=float)
    index = match_frames(p_times, d_times)
    dic_ds = windowed_velocity(dic_ds, window)
    window = int(dic_ds.attrs["velocity_window_frames"])
    if isinstance(min_speed, str):
        # the noise of the velocity that is fitted, i.e. after the window's averaging
        min_speed = NOISE_FLOOR_FACTOR * speed_noise_floor(dic_ds, threshold)
    p_in = float(pressure_ds.attrs["p_in"])
    p_out = float(pressure_ds.attrs.get("p_out", 0.0))
    gap = float(pressure_ds.attrs.get("gap", 1e-3)) if gap is None else gap
    gx_coords = np.asarray(pressure_ds["x"], dtype=float)
    gy_coords = np.asarray(pressure_ds["y"], dtype=float)
    spacing = (_uniform_step(gx_coords, "x"), _uniform_step(gy_coords, "y"))
    width = float(pressure_ds.attrs.get("width", gy_coords[-1] + 0.5 * spacing[1]))
    ydim, xdim = subset_dims(dic_ds)
    x = np.asarray(dic_ds[xdim], dtype=float)
    y = np.asarray(dic_ds[ydim], dtype=float)
    pressure = pressure_ds[name].transpose("time", "x", "y")
    has_mask = "channel_mask" in pressure_ds
    if has_mask:
        masks = pressure_ds["channel_mask"].transpose("time", "x", "y")
    fields = {k: dic_ds[k].transpose("time", ydim, xdim) for k in ("u", "v", "vx", "vy")}

    n = d_times.size
    fits = []
    tips = np.zeros((n, 2))
    lengths = np.zeros(n)
    c_mean = np.full(n, np.nan)
    c_count = np.zeros(n, dtype=int)
    for k in range(n):
        j = int(index[k])
        mask = np.asarray(masks[j]).astype(bool) if has_mask else None
        gx, gy = pressure_gradient(np.asarray(pressure[j]), spacing, p_in, p_out, mask)
        gx_p = interpolate_to_points(gx, gx_coords, gy_coords, x, y)
        gy_p = interpolate_to_points(gy, gx_coords, gy_coords, x, y)
        if has_mask and mask.any():
            tip = channel_tip(mask.T, gx_coords, gy_coords)
            tip_x, tip_y = (tip.x, tip.y) if tip.col >= 0 else (0.0, 0.5 * width)
            lengths[k] = channel_length(mask.T, spacing[0])
        else:
            tip_x, tip_y = 0.0, 0.5 * width
        tips[k] = tip_x, tip_y
        region = front_region(x, y, tip_x, width, fraction)
        speed = np.hypot(np.asarray(fields["vx"][k]), np.asarray(fields["vy"][k]))
        if min_speed is not None:
            region = region & (speed > min_speed)
        fits.append(bingham_fit(np.hypot(gx_p, gy_p)[region], speed[region], gap))
        c_map = direction_correlation(gx_p, gy_p, np.asarray(fields["u"][k]),
                                      np.asarray(fields["v"][k]), threshold)
        c_mean[k], c_count[k] = mean_direction_correlation(c_map)

    def col(attr):
        return np.array([getattr(f, attr) for f in fits], dtype=float)

    spec = {
        "alpha": ("alpha", "m2 Pa-1 s-1", "slope alpha of |v| = alpha |grad P| + c"),
        "alpha_error": ("alpha_error", "m2 Pa-1 s-1", "standard error of alpha"),
        "intercept": ("intercept", "m s-1", "intercept c of the fit"),
        "intercept_error": ("intercept_error", "m s-1", "standard error of c"),
        "threshold_gradient": ("threshold_gradient", "Pa m-1", "threshold gradient -c/alpha"),
        "threshold_gradient_error": ("threshold_gradient_error", "Pa m-1",
                                     "standard error of the threshold gradient"),
        "bingham_viscosity": ("viscosity", "Pa s", "Bingham viscosity h^2/alpha"),
        "bingham_viscosity_error": ("viscosity_error", "Pa s",
                                    "standard error of the Bingham viscosity"),
        "fit_residual_std": ("residual_std", "m s-1", "standard deviation of the fit residuals"),
    }
    data = {key: ("time", col(attr), {"units": units, "long_name": long_name})
            for key, (attr, units, long_name) in spec.items()}
    data["fit_points"] = ("time", col("n_points").astype(np.int64),
                          {"units": "1", "long_name": "number of points in the fit"})
    data["tip_x"] = ("time", tips[:, 0], {"units": "m", "long_name": "x of the channel tip"})
    data["tip_y"] = ("time", tips[:, 1], {"units": "m", "long_name": "y of the channel tip"})
    data["direction_correlation_mean"] = ("time", c_mean, {
        "units": "1", "long_name": "mean cos angle between -grad P and displacement"})
    data["direction_correlation_points"] = ("time", c_count, {
        "units": "1", "long_name": "points with displacement above the threshold"})
    data["channel_length"] = ("time", lengths, {
        "units": "m", "long_name": "channel length from the inlet face"})
    attrs = {"gap": gap, "displacement_threshold": threshold, "width_fraction": fraction,
             "pressure_variable": name, "velocity_window_frames": window,
             "velocity_window_s": float(dic_ds.attrs["velocity_window_s"]),
             "min_speed": -1.0 if min_speed is None else float(min_speed),
             "fit": FIT_ALL_POINTS if min_speed is None else
             f"points of the region faster than {float(min_speed):.3g} m/s"}
    if compaction_time is not None:
        t_c = check_positive("compaction_time", compaction_time)
        data["t_over_tc"] = ("time", d_times / t_c, {
            "units": "1", "long_name": "time over compaction time"})
        attrs["compaction_time"] = t_c
    out = xr.Dataset(data, coords={"time": ("time", d_times, {"units": "s"})}, attrs=attrs)
    by_growth = direction_correlation_by_growth(d_times, c_mean, c_count, lengths, growth_step)
    return out.merge(by_growth, combine_attrs="no_conflicts")


#: variables of the mobilised-points fit kept next to the all-points fit
_MOBILISED = ("alpha", "alpha_error", "intercept", "threshold_gradient",
              "threshold_gradient_error", "bingham_viscosity", "fit_points")


def rheology_dataset(
    pressure_ds: xr.Dataset,
    dic_ds: xr.Dataset,
    *,
    threshold: float = DISPLACEMENT_THRESHOLD,
    compaction_time: float | None = None,
    window: int | None = None,
    **kwargs,
) -> xr.Dataset:
    """Both Bingham fits of every DIC frame in one dataset (eq:alphafit, eq:Bingham).

    The paper says only that it fits "the average velocity magnitude as function of
    pressure gradient" in the region ahead of the tip; which points enter is the
    project's reading, so both are kept and labelled (attributes ``fit_all_points``
    and ``fit_mobilised``):

    * the *all-points fit* (``alpha``, ``threshold_gradient``, …): every point of the
      region, as :func:`rheology_from_datasets` without ``min_speed``. Resting points
      below the disordered threshold flatten its line (on the default virtual run
      α comes out at a fraction of the truth and ∇P_c far below it);
    * the *mobilised-points fit* (``alpha_mobilised``, ``threshold_gradient_mobilised``,
      …): the same region restricted to points faster than five times the noise of
      the averaged velocity at rest (``min_speed="noise"``); the speed used is the
      attribute ``min_speed_mobilised`` [m/s].

    Both fit the velocities averaged over ``window`` frames (default the paper's
    10 ms). Keyword arguments go to both fits.
    """
    dic_ds = windowed_velocity(dic_ds, window)
    every = rheology_from_datasets(pressure_ds, dic_ds, threshold=threshold,
                                   compaction_time=compaction_time, **kwargs)
    mobilised = rheology_from_datasets(pressure_ds, dic_ds, threshold=threshold,
                                       compaction_time=compaction_time, min_speed="noise",
                                       **kwargs)
    out = every.copy()
    for name in _MOBILISED:
        var = mobilised[name].copy()
        var.attrs["long_name"] = var.attrs["long_name"] + " (mobilised-points fit)"
        out[f"{name}_mobilised"] = var
    for name in _MOBILISED:
        out[name].attrs["long_name"] = out[name].attrs["long_name"] + " (all-points fit)"
    del out.attrs["fit"]
    out.attrs.update(fit_all_points=FIT_ALL_POINTS, fit_mobilised=FIT_MOBILISED,
                     min_speed_mobilised=mobilised.attrs["min_speed"],
                     min_speed_mobilised_units="m s-1",
                     title="Bingham rheology of the packing ahead of the channel tip")
    return out


def gradient_at_points(pressure_ds: xr.Dataset, dic_ds: xr.Dataset, k: int, *,
                       use_laplace: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """``∇P`` of the pressure record at DIC frame ``k``'s time, on the DIC points.

    Parameters
    ----------
    pressure_ds, dic_ds : xarray.Dataset
        As in :func:`rheology_from_datasets`.
    k : int
        Index of the DIC frame.
    use_laplace : bool
        Take ``laplace_pressure`` instead of the diffusing ``pressure``.

    Returns
    -------
    (grad_x, grad_y) : tuple of numpy.ndarray, shape (len(y), len(x))
        [Pa/m] in the image layout; NaN in the channel and outside the domain.
    """
    name = "laplace_pressure" if use_laplace else "pressure"
    t = float(np.asarray(dic_ds["time"], dtype=float)[k])
    j = int(match_frames(pressure_ds["time"].values, [t])[0])
    gx_coords = np.asarray(pressure_ds["x"], dtype=float)
    gy_coords = np.asarray(pressure_ds["y"], dtype=float)
    spacing = (_uniform_step(gx_coords, "x"), _uniform_step(gy_coords, "y"))
    mask = None
    if "channel_mask" in pressure_ds:
        mask = pressure_ds["channel_mask"].isel(time=j).transpose("x", "y").values.astype(bool)
    p = pressure_ds[name].isel(time=j).transpose("x", "y").values
    gx, gy = pressure_gradient(p, spacing, float(pressure_ds.attrs["p_in"]),
                               float(pressure_ds.attrs.get("p_out", 0.0)), mask)
    ydim, xdim = subset_dims(dic_ds)
    x = np.asarray(dic_ds[xdim], dtype=float)
    y = np.asarray(dic_ds[ydim], dtype=float)
    return (interpolate_to_points(gx, gx_coords, gy_coords, x, y),
            interpolate_to_points(gy, gx_coords, gy_coords, x, y))


def direction_correlation_map(pressure_ds: xr.Dataset, dic_ds: xr.Dataset, k: int,
                              threshold: float = DISPLACEMENT_THRESHOLD) -> np.ndarray:
    """``C_dir`` map of DIC frame ``k`` (paper eq:dotprod, Figs. G top and J).

    Between ``−∇P`` at the frame's time and the frame's own 1 ms displacement
    ``(u, v)``, where ``|u| > threshold``.

    Returns
    -------
    numpy.ndarray, shape (len(y), len(x))
        ``cos θ``; NaN where not evaluated.
    """
    gx, gy = gradient_at_points(pressure_ds, dic_ds, k)
    ydim, xdim = subset_dims(dic_ds)
    u = dic_ds["u"].isel(time=k).transpose(ydim, xdim).values
    v = dic_ds["v"].isel(time=k).transpose(ydim, xdim).values
    return direction_correlation(gx, gy, u, v, threshold)
