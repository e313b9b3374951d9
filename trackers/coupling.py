"""Coupling between pore pressure and bead motion: direction correlation and rheology.

* Direction correlation (paper eq:dotprod): ``C_dir = cos θ`` between the driving
  force ``−∇P`` and the bead displacement ``u_g``, evaluated only where
  ``|u_g|`` exceeds the noise level (paper: 70 µm, 1/10 px).
* Bingham fit (eq:alphafit, eq:Bingham): in the region ahead of the channel tip
  spanning the central half of the width, ``|v_g| = α |∇P| + c`` by least squares;
  the threshold gradient is ``∇P_c = −c/α`` and the Bingham viscosity
  ``μ_B = h² / α`` with the cell gap ``h``. The paper's ``∇P_c ≈ ∇P_c,min
  sqrt(t_c / t)`` (eq:thresh) is a description of the fitted thresholds over time.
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

from pde_granular.validation import check_positive
from pde_granular.analysis.profiles import pressure_gradient

from .patterns import channel_tip

__all__ = [
    "direction_correlation",
    "mean_direction_correlation",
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
]

#: a resting point's speed exceeds this many noise standard deviations with
#: probability exp(-k²/2) = 4e-6 (Rayleigh tail of two Gaussian components)
NOISE_FLOOR_FACTOR = 5.0

#: paper's noise level of the displacement: one tenth of a 0.7 mm pixel [m]
DISPLACEMENT_THRESHOLD = 70e-6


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
    ix = np.asarray(image_ds["x"], dtype=float)
    iy = np.asarray(image_ds["y"], dtype=float)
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
    window: int = 1,
    min_speed: float | str | None = None,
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
    window : int
        Number of consecutive DIC frames, centred on each frame, over which the
        velocities are averaged before the fit (the paper averages over 10 ms, i.e.
        ``window=10`` at 1 ms frames; an even window extends one frame further into
        the past). The displacement for ``C_dir`` stays the frame's own increment.
    min_speed : float or "noise", optional
        Fit only points moving faster than this [m/s], i.e. the mobilised part of the
        region. Below the threshold the beads rest whatever ``|∇P|`` is, and such
        points flatten the fitted line; without it (the default) every point of the
        region enters, as in the paper. ``"noise"`` takes five times the velocity
        noise of the points at rest (:func:`speed_noise_floor`), above which a
        resting point is found with probability 4e-6.

    Returns
    -------
    xarray.Dataset
        On ``time``: ``alpha`` (m2 Pa-1 s-1), ``alpha_error``, ``intercept`` (m s-1),
        ``intercept_error``, ``threshold_gradient`` (Pa m-1),
        ``threshold_gradient_error``, ``bingham_viscosity`` (Pa s),
        ``bingham_viscosity_error``, ``fit_points`` (1), ``tip_x``, ``tip_y`` (m),
        ``direction_correlation_mean`` (1), ``direction_correlation_points`` (1) and,
        with ``compaction_time``, ``t_over_tc`` (1).
    """
    if isinstance(min_speed, str):
        if min_speed != "noise":
            raise ValueError(f"`min_speed` must be a speed in m/s, 'noise' or None, got {min_speed!r}")
        min_speed = NOISE_FLOOR_FACTOR * speed_noise_floor(dic_ds, threshold)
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
    p_in = float(pressure_ds.attrs["p_in"])
    p_out = float(pressure_ds.attrs.get("p_out", 0.0))
    gap = float(pressure_ds.attrs.get("gap", 1e-3)) if gap is None else gap
    gx_coords = np.asarray(pressure_ds["x"], dtype=float)
    gy_coords = np.asarray(pressure_ds["y"], dtype=float)
    spacing = (_uniform_step(gx_coords, "x"), _uniform_step(gy_coords, "y"))
    width = float(pressure_ds.attrs.get("width", gy_coords[-1] + 0.5 * spacing[1]))
    x = np.asarray(dic_ds["x"], dtype=float)
    y = np.asarray(dic_ds["y"], dtype=float)
    pressure = pressure_ds[name].transpose("time", "x", "y")
    has_mask = "channel_mask" in pressure_ds
    if has_mask:
        masks = pressure_ds["channel_mask"].transpose("time", "x", "y")
    fields = {k: dic_ds[k].transpose("time", "y", "x") for k in ("u", "v", "vx", "vy")}
    window = int(window)
    if window < 1:
        raise ValueError(f"`window` must be a whole number of frames >= 1, got {window}")
    if window > 1:
        # centred running mean over the frames (NaN-aware, shortened at the ends)
        for key in ("vx", "vy"):
            fields[key] = fields[key].rolling(time=window, center=True, min_periods=1).mean()

    n = d_times.size
    fits = []
    tips = np.zeros((n, 2))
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
    attrs = {"gap": gap, "displacement_threshold": threshold, "width_fraction": fraction,
             "pressure_variable": name, "velocity_window_frames": window,
             "min_speed": -1.0 if min_speed is None else float(min_speed)}
    if compaction_time is not None:
        t_c = check_positive("compaction_time", compaction_time)
        data["t_over_tc"] = ("time", d_times / t_c, {
            "units": "1", "long_name": "time over compaction time"})
        attrs["compaction_time"] = t_c
    return xr.Dataset(data, coords={"time": ("time", d_times, {"units": "s"})}, attrs=attrs)


#: variables of the mobilised-only fit kept next to the paper's fit
_MOBILISED = ("alpha", "alpha_error", "threshold_gradient", "threshold_gradient_error",
              "bingham_viscosity", "fit_points")


def rheology_dataset(
    pressure_ds: xr.Dataset,
    dic_ds: xr.Dataset,
    *,
    threshold: float = DISPLACEMENT_THRESHOLD,
    compaction_time: float | None = None,
    **kwargs,
) -> xr.Dataset:
    """The paper's Bingham fit and the fit over the mobilised points, in one dataset.

    The variables of :func:`rheology_from_datasets` (every point of the region ahead
    of the tip, as in the paper) plus ``alpha_mobilised``,
    ``threshold_gradient_mobilised``, … of the same fit restricted to points faster
    than five times the velocity noise (``min_speed="noise"``); the speed used is
    the attribute ``min_speed_mobilised`` [m/s]. Keyword arguments go to both fits.
    """
    paper = rheology_from_datasets(pressure_ds, dic_ds, threshold=threshold,
                                   compaction_time=compaction_time, **kwargs)
    mobilised = rheology_from_datasets(pressure_ds, dic_ds, threshold=threshold,
                                       compaction_time=compaction_time, min_speed="noise",
                                       **kwargs)
    out = paper.copy()
    for name in _MOBILISED:
        var = mobilised[name].copy()
        var.attrs["long_name"] = var.attrs["long_name"] + " (mobilised points only)"
        out[f"{name}_mobilised"] = var
    out.attrs["min_speed_mobilised"] = mobilised.attrs["min_speed"]
    out.attrs["min_speed_mobilised_units"] = "m s-1"
    out.attrs["title"] = "Bingham rheology of the packing ahead of the channel tip"
    return out
