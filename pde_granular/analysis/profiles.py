"""Pressure profiles, characteristic depths and pressure gradients (paper Figs. A–D).

Everything here works on pressure fields in py-pde's ``[x, y]`` layout on the grid of
:class:`pde_granular.geometry.HeleShawCell`: cell-centred, the Dirichlet values
``P = p_in`` and ``P = p_out`` on the faces ``x = 0`` and ``x = length``, zero flux
across ``y = 0`` and ``y = width``. Pressures are Pa, lengths m, times s.

The characteristic depth ``s`` is where the width-averaged profile ``P_x`` first
falls to ``p_in / e``; ``s_D`` for the diffusing field, ``s_L`` for the Laplace
(steady) field of the same frame, and ``s_L − s_D`` relaxes to zero as the diffusing
field approaches steady state (paper Fig. B).
"""

from __future__ import annotations

import math

import numpy as np
import xarray as xr

from ..validation import check_positive
from ..references.analytic import analytic_pressure_1d

__all__ = [
    "width_averaged_profile",
    "characteristic_depth",
    "rigid_reference_depths",
    "pressure_gradient",
    "gradient_magnitude",
    "depth_analysis",
    "profiles_dataset",
]

#: the level ``P_x(s) = p_in / e`` defining the characteristic depth
DEPTH_LEVEL = math.exp(-1.0)


def _field_data(name: str, pressure) -> np.ndarray:
    """Data of a ScalarField, DataArray or array, as float array ``[..., x, y]``."""
    if isinstance(pressure, xr.DataArray):
        if "x" in pressure.dims and "y" in pressure.dims:
            others = [d for d in pressure.dims if d not in ("x", "y")]
            pressure = pressure.transpose(*others, "x", "y")
        return np.asarray(pressure.values, dtype=float)
    data = getattr(pressure, "data", pressure)  # py-pde ScalarField
    arr = np.asarray(data, dtype=float)
    if arr.ndim < 2:
        raise ValueError(
            f"`{name}` must be a field with layout [..., x, y] (py-pde data), got shape "
            f"{arr.shape}"
        )
    return arr


def width_averaged_profile(pressure) -> np.ndarray:
    """Width-averaged pressure profile ``P_x(x)`` [Pa] (paper Fig. A).

    Parameters
    ----------
    pressure : ScalarField, xarray.DataArray or array_like, layout ``[..., x, y]``
        Pressure [Pa]; a DataArray is averaged over its ``y`` dimension whatever its
        order, arrays over their last axis. Leading axes (e.g. time) are kept.

    Returns
    -------
    numpy.ndarray, shape ``[..., nx]``
        Mean over the width of the cell; channel cells (held at ``p_in``) are
        included, as in the paper.
    """
    return _field_data("pressure", pressure).mean(axis=-1)


def characteristic_depth(
    profile, x, p_in: float, *, level: float = DEPTH_LEVEL, include_inlet: bool = True
):
    """Depth ``s`` where a profile first falls to ``level * p_in`` [m] (paper Fig. B).

    Parameters
    ----------
    profile : array_like, shape ``[..., nx]``
        Width-averaged pressure [Pa] at the positions ``x``; leading axes are kept.
    x : array_like, shape ``(nx,)``
        Increasing positions [m] (cell centres).
    p_in : float
        Inlet pressure [Pa].
    level : float
        Fraction of ``p_in`` defining the depth (paper: 1/e).
    include_inlet : bool
        Prepend the inlet face value ``P(0) = p_in``, which is the Dirichlet
        condition of the grid; needed when the profile falls below the level within
        the first half cell (the first millisecond at the paper's diffusivity).

    Returns
    -------
    float or numpy.ndarray
        Linear interpolation of the first downward crossing of ``level * p_in``; NaN
        where the profile never reaches the level (or starts below it).
    """
    prof = np.asarray(profile, dtype=float)
    x = np.asarray(x, dtype=float)
    p_in = check_positive("p_in", p_in)
    if not 0 < level < 1:
        raise ValueError(f"`level` must lie strictly between 0 and 1, got {level}")
    if x.ndim != 1 or prof.ndim < 1 or prof.shape[-1] != x.size:
        raise ValueError(
            f"`profile` must end with an axis of len(x) = {x.size}, got shape {prof.shape}"
        )
    if x.size > 1 and np.any(np.diff(x) <= 0):
        raise ValueError("`x` must increase strictly")
    if include_inlet:
        if x[0] <= 0:
            raise ValueError("with `include_inlet`, all `x` must lie inside (x > 0)")
        x = np.concatenate([[0.0], x])
        prof = np.concatenate([np.full(prof.shape[:-1] + (1,), p_in), prof], axis=-1)
    target = level * p_in
    flat = prof.reshape(-1, x.size)
    out = np.full(flat.shape[0], np.nan)
    for k, p in enumerate(flat):
        below = np.flatnonzero(~(p > target))  # NaN counts as "not above"
        if below.size == 0 or below[0] == 0 or not np.isfinite(p[below[0]]):
            continue
        j = below[0]
        p0, p1 = p[j - 1], p[j]
        frac = (p0 - target) / (p0 - p1) if p0 != p1 else 0.0
        out[k] = x[j - 1] + frac * (x[j] - x[j - 1])
    out = out.reshape(prof.shape[:-1])
    return float(out) if out.ndim == 0 else out


def rigid_reference_depths(
    times, length: float, diffusivity: float, p_in: float, n_points: int = 4001
) -> tuple[np.ndarray, float]:
    """Characteristic depths of the rigid 1-D medium (paper Fig. B, case I).

    Parameters
    ----------
    times : array_like
        Times after the start of injection [s], ``t > 0``.
    length, diffusivity, p_in : float
        L [m], D [m²/s] and inlet pressure [Pa] of :func:`analytic_pressure_1d`.
    n_points : int
        Resolution of the x sampling on which the crossing is interpolated; the
        linear-interpolation error is below ``1e-7 L`` for the default.

    Returns
    -------
    s_diffusing : numpy.ndarray
        ``s_D(t)`` [m] of the analytic diffusing profile (eq:analytic).
    s_laplace : float
        ``s_L = L (1 − 1/e)`` [m] of the linear steady profile.
    """
    times = np.atleast_1d(np.asarray(times, dtype=float))
    if np.any(times <= 0):
        raise ValueError("`times` must be positive (s_D is zero at t = 0)")
    length = check_positive("length", length)
    x = np.linspace(0.0, length, int(n_points))[1:]
    profiles = analytic_pressure_1d(x[None, :], times[:, None], length, diffusivity, p_in)
    s_d = characteristic_depth(profiles, x, p_in)
    return np.atleast_1d(s_d), length * (1.0 - DEPTH_LEVEL)


def pressure_gradient(
    pressure, spacing, p_in: float, p_out: float = 0.0, channel_mask=None
) -> tuple[np.ndarray, np.ndarray]:
    """Pressure gradient ``(∂P/∂x, ∂P/∂y)`` [Pa/m] by central differences.

    The ghost cells follow the grid's boundary convention: Dirichlet values on the
    x faces (``ghost = 2 p_face − P``, i.e. py-pde's ``{"value": ...}``) and zero flux
    across the y faces (``ghost = P``). This is the gradient py-pde computes with
    the same boundary conditions.

    Parameters
    ----------
    pressure : ScalarField, xarray.DataArray or array_like, layout ``[..., x, y]``
        Pressure [Pa]; leading axes (e.g. time) are kept.
    spacing : float or (float, float)
        Grid spacing ``(dx, dy)`` [m].
    p_in, p_out : float
        Face values at ``x = 0`` and ``x = length`` [Pa].
    channel_mask : array_like of bool, optional
        ``[..., x, y]``; the gradient is set to NaN inside the channel, where the
        pressure is imposed and no packing exists.

    Returns
    -------
    (grad_x, grad_y) : tuple of numpy.ndarray, layout ``[..., x, y]``
    """
    p = _field_data("pressure", pressure)
    if np.ndim(spacing) == 0:
        dx = dy = check_positive("spacing", spacing)
    else:
        dx, dy = (check_positive("spacing", s) for s in spacing)
    p_in = float(p_in)
    p_out = float(p_out)
    left = 2.0 * p_in - p[..., :1, :]
    right = 2.0 * p_out - p[..., -1:, :]
    px = np.concatenate([left, p, right], axis=-2)
    grad_x = (px[..., 2:, :] - px[..., :-2, :]) / (2.0 * dx)
    py = np.concatenate([p[..., :1], p, p[..., -1:]], axis=-1)
    grad_y = (py[..., 2:] - py[..., :-2]) / (2.0 * dy)
    if channel_mask is not None:
        mask = np.broadcast_to(np.asarray(channel_mask, dtype=bool), p.shape)
        grad_x = np.where(mask, np.nan, grad_x)
        grad_y = np.where(mask, np.nan, grad_y)
    return grad_x, grad_y


def gradient_magnitude(pressure, spacing, p_in: float, p_out: float = 0.0,
                       channel_mask=None) -> np.ndarray:
    """``|∇P| = sqrt((∂P/∂x)² + (∂P/∂y)²)`` [Pa/m] (paper Fig. CD, right).

    Same arguments as :func:`pressure_gradient`.
    """
    gx, gy = pressure_gradient(pressure, spacing, p_in, p_out, channel_mask)
    return np.hypot(gx, gy)


def depth_analysis(pressure_ds: xr.Dataset) -> xr.Dataset:
    """Profiles and characteristic depths of every frame of a stored pressure file.

    Parameters
    ----------
    pressure_ds : xarray.Dataset
        Pressure file: ``pressure`` [Pa] on dims ``(time, x, y)``, optional
        ``laplace_pressure`` [Pa], global attribute ``p_in`` [Pa].

    Returns
    -------
    xarray.Dataset
        ``pressure_profile`` (time, x) Pa, ``depth_diffusing`` (time) m and, when the
        file holds the Laplace field, ``laplace_profile`` (time, x) Pa,
        ``depth_laplace`` and ``depth_difference`` (time) m.
    """
    if "pressure" not in pressure_ds:
        raise KeyError(
            f"the pressure dataset has no `pressure` variable; found "
            f"{sorted(pressure_ds.data_vars)}"
        )
    if "p_in" not in pressure_ds.attrs:
        raise KeyError("the pressure dataset lacks the global attribute `p_in` (Pa)")
    laplace = None
    if "laplace_pressure" in pressure_ds:
        laplace = width_averaged_profile(pressure_ds["laplace_pressure"].transpose("time", "x", "y"))
    return profiles_dataset(
        pressure_ds["time"], pressure_ds["x"], float(pressure_ds.attrs["p_in"]),
        width_averaged_profile(pressure_ds["pressure"].transpose("time", "x", "y")), laplace)


def profiles_dataset(time, x, p_in: float, pressure_profile, laplace_profile=None) -> xr.Dataset:
    """Profiles and characteristic depths as stored in ``analysis.nc``.

    Parameters
    ----------
    time : array_like or xarray.DataArray
        Times of the profiles [s].
    x : array_like or xarray.DataArray
        Cell centres along the flow [m].
    p_in : float
        Inlet overpressure [Pa]; the depths are where ``P_x = p_in / e``.
    pressure_profile : array_like
        Width-averaged diffusing pressure ``P_x`` [Pa], shape ``(time, x)``.
    laplace_profile : array_like, optional
        Width-averaged Laplace pressure [Pa] of the same channels, shape ``(time, x)``.

    Returns
    -------
    xarray.Dataset
        ``pressure_profile``, ``depth_diffusing`` and, with ``laplace_profile``,
        ``laplace_profile``, ``depth_laplace``, ``depth_difference`` (names, units
        and long names of :data:`pde_granular.io.schema.PROFILE_VARIABLES`).
    """
    from ..io.schema import PROFILE_VARIABLES

    x_values = np.asarray(x, dtype=float)
    prof = np.asarray(pressure_profile, dtype=float).reshape(np.size(time), x_values.size)
    data = {"pressure_profile": prof,
            "depth_diffusing": np.atleast_1d(characteristic_depth(prof, x_values, p_in))}
    if laplace_profile is not None:
        lap = np.asarray(laplace_profile, dtype=float).reshape(prof.shape)
        data["laplace_profile"] = lap
        data["depth_laplace"] = np.atleast_1d(characteristic_depth(lap, x_values, p_in))
        data["depth_difference"] = data["depth_laplace"] - data["depth_diffusing"]
    out = xr.Dataset(coords={"time": time, "x": x}, attrs={"p_in": p_in})
    for name, values in data.items():
        spec = PROFILE_VARIABLES[name]
        out[name] = (spec.dims, values, {"units": spec.units, "long_name": spec.long_name})
    return out
