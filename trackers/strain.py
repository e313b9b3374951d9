"""Green–Lagrange and small strains from a displacement field (paper eq:strain).

Displacement gradients come from a least-squares plane fit ``u ≈ a + b ξ + c η`` over
a square window of ``(2 w + 1)²`` grid points around each point, using only the
finite neighbours (NaN-aware); an affine field is reproduced exactly. With the
gradients,

    E_xx = ∂u/∂x + ½[(∂u/∂x)² + (∂v/∂x)²]
    E_yy = ∂v/∂y + ½[(∂u/∂y)² + (∂v/∂y)²]
    E_xy = ½(∂u/∂y + ∂v/∂x) + ½(∂u/∂x ∂u/∂y + ∂v/∂x ∂v/∂y)

and the small strains ε_xx = ∂u/∂x, ε_yy = ∂v/∂y, γ_xy = ½(∂u/∂y + ∂v/∂x) (the paper's
definition: the tensorial shear, half the engineering shear), ε_v = ε_xx + ε_yy.
"""

from __future__ import annotations

import numpy as np
import xarray as xr
from scipy import ndimage

from pde_granular.io.schema import subset_dims
from pde_granular.validation import check_positive

__all__ = ["displacement_gradient", "green_lagrange_strain"]


def _uniform_spacing(values: np.ndarray, name: str) -> float:
    if values.size < 2:
        return 1.0
    d = np.diff(values.astype(float))
    if not np.allclose(d, d[0], rtol=1e-6, atol=0):
        raise ValueError(f"coordinate `{name}` must be uniformly spaced for the plane fit")
    return float(d[0])


def displacement_gradient(
    u: np.ndarray,
    v: np.ndarray,
    dx: float,
    dy: float,
    window_radius: int = 2,
    min_points: int | None = None,
) -> tuple[np.ndarray, ...]:
    """NaN-aware least-squares gradients of ``u, v`` on a regular ``[y, x]`` grid.

    Parameters
    ----------
    u, v : ndarray (ny, nx)
        Displacement components; NaN marks missing points.
    dx, dy : float
        Grid spacings (same length unit as ``u, v`` for dimensionless gradients).
    window_radius : int
        Half width ``w`` of the fitting window, in grid points.
    min_points : int, optional
        Fewest finite points in a window (default: half the window, at least 3).

    Returns
    -------
    du_dx, du_dy, dv_dx, dv_dy : ndarray (ny, nx)
        NaN where the centre is missing or too few (or collinear) neighbours exist.
    """
    w = int(window_radius)
    if w != window_radius or w < 1:
        raise ValueError(f"`window_radius` must be a positive integer (grid points), got {window_radius!r}")
    size = 2 * w + 1
    if min_points is None:
        min_points = max(3, (size * size + 1) // 2)
    jj, ii = np.mgrid[-w : w + 1, -w : w + 1]
    kx = ii * dx
    ky = jj * dy
    valid = np.isfinite(u) & np.isfinite(v)
    m = valid.astype(float)
    uu = np.where(valid, u, 0.0)
    vv = np.where(valid, v, 0.0)

    def corr(a, kernel):
        # out[p] = Σ_k kernel[k] a[p + k]: neighbour p + k sits at offset k
        return ndimage.correlate(a, kernel, mode="constant", cval=0.0)

    one = np.ones((size, size))
    s = corr(m, one)
    sx = corr(m, kx)
    sy = corr(m, ky)
    sxx = corr(m, kx * kx)
    sxy = corr(m, kx * ky)
    syy = corr(m, ky * ky)
    with np.errstate(invalid="ignore", divide="ignore"):
        xm = sx / s
        ym = sy / s
        cxx = sxx - s * xm * xm
        cxy = sxy - s * xm * ym
        cyy = syy - s * ym * ym
        det = cxx * cyy - cxy * cxy
        ok = valid & (s >= min_points) & (det > 1e-10 * np.abs(cxx * cyy))
        out = []
        for f in (uu, vv):
            sf = corr(f, one)
            cxf = corr(f, kx) - xm * sf
            cyf = corr(f, ky) - ym * sf
            gx = (cyy * cxf - cxy * cyf) / det
            gy = (cxx * cyf - cxy * cxf) / det
            out.append(np.where(ok, gx, np.nan))
            out.append(np.where(ok, gy, np.nan))
    return tuple(out)  # du_dx, du_dy, dv_dx, dv_dy


def green_lagrange_strain(
    displacement: xr.Dataset,
    *,
    window_radius: int = 2,
    frame_interval: float | None = None,
    pixel_size: float | None = None,
    u: str = "u",
    v: str = "v",
    min_points: int | None = None,
) -> xr.Dataset:
    """Strains of a displacement field on a regular grid [eq:strain].

    Parameters
    ----------
    displacement : xarray.Dataset
        Variables ``u``, ``v`` on dims ``(y_subset, x_subset)`` (a DIC file or SI
        result) or ``(y, x)`` (a pixel result of ``correlate``); the strains are on
        the same dims. Units
        are read from the ``units`` attributes; when the displacement and the
        coordinates are in different units (``px`` and ``m``), ``pixel_size`` converts.
    window_radius : int
        Half width of the plane-fit window in grid points (the strain window).
    frame_interval : float, optional
        Time between the two images [s]; when given (for an incremental field) the
        rates ``volumetric_rate`` and ``shear_rate`` [s⁻¹] are added.
    pixel_size : float, optional
        [m/px], only needed for mixed units.
    u, v : str
        Names of the displacement variables (e.g. ``"u_total"``).
    min_points : int, optional
        Fewest finite points per window (default: half the window).

    Returns
    -------
    xarray.Dataset
        ``exx, eyy, exy`` (Green–Lagrange), ``epsilon_xx, epsilon_yy, gamma_xy``
        (small strain), ``volumetric`` and the four gradients, all dimensionless.

    Examples
    --------
    A uniform 1 % stretch along x: the small strain is 0.01, the Green–Lagrange
    strain adds half its square.

    >>> x, y = np.arange(0.0, 0.02, 1e-3), np.arange(0.0, 0.01, 1e-3)   # [m]
    >>> X, Y = np.meshgrid(x, y)
    >>> field = xr.Dataset({"u": (("y", "x"), 0.01 * X), "v": (("y", "x"), 0.0 * X)},
    ...                    coords={"x": x, "y": y})
    >>> strain = green_lagrange_strain(field)
    >>> round(float(strain.exx[5, 10]), 8), round(float(strain.epsilon_xx[5, 10]), 8)
    (0.01005, 0.01)
    """
    if not isinstance(displacement, xr.Dataset):
        raise TypeError(f"`displacement` must be an xarray.Dataset, got {type(displacement).__name__}")
    for name in (u, v):
        if name not in displacement:
            raise KeyError(f"`displacement` has no variable `{name}`; it has {list(displacement.data_vars)}")
    du = displacement[u]
    # a DIC file's subset coordinates, or the plain y, x of a pixel result
    dims = subset_dims(displacement)
    if du.dims != dims or displacement[v].dims != dims:
        raise ValueError(f"`{u}` and `{v}` must have dims {dims}, got {du.dims}")
    ydim, xdim = dims
    x = np.asarray(displacement[xdim].values, dtype=float)
    y = np.asarray(displacement[ydim].values, dtype=float)
    uu = np.asarray(du.values, dtype=float)
    vv = np.asarray(displacement[v].values, dtype=float)
    unit_u = du.attrs.get("units")
    unit_x = displacement[xdim].attrs.get("units")
    if unit_u and unit_x and unit_u != unit_x:
        if {unit_u, unit_x} != {"px", "m"}:
            raise ValueError(f"cannot combine displacement units {unit_u!r} with coordinate units {unit_x!r}")
        if pixel_size is None:
            raise ValueError(
                f"displacement in {unit_u!r} but coordinates in {unit_x!r}: give `pixel_size` [m/px]"
            )
        ps = check_positive("pixel_size", pixel_size)
        if unit_u == "px":
            uu, vv = uu * ps, vv * ps
        else:
            x, y = x * ps, y * ps
    grads = displacement_gradient(
        uu, vv, _uniform_spacing(x, "x"), _uniform_spacing(y, "y"), window_radius, min_points
    )
    ux, uy, vx, vy = grads
    exx = ux + 0.5 * (ux * ux + vx * vx)
    eyy = vy + 0.5 * (uy * uy + vy * vy)
    exy = 0.5 * (uy + vx) + 0.5 * (ux * uy + vx * vy)
    gamma = 0.5 * (uy + vx)

    def var(values, long_name, units="1"):
        return (dims, values, {"units": units, "long_name": long_name})

    data = {
        "du_dx": var(ux, "displacement gradient du/dx"),
        "du_dy": var(uy, "displacement gradient du/dy"),
        "dv_dx": var(vx, "displacement gradient dv/dx"),
        "dv_dy": var(vy, "displacement gradient dv/dy"),
        "exx": var(exx, "Green-Lagrange strain E_xx"),
        "eyy": var(eyy, "Green-Lagrange strain E_yy"),
        "exy": var(exy, "Green-Lagrange strain E_xy"),
        "epsilon_xx": var(ux, "small strain epsilon_xx = du/dx"),
        "epsilon_yy": var(vy, "small strain epsilon_yy = dv/dy"),
        "gamma_xy": var(gamma, "small shear strain gamma_xy = (du/dy + dv/dx)/2 (paper's definition)"),
        "volumetric": var(ux + vy, "volumetric strain epsilon_v = epsilon_xx + epsilon_yy"),
    }
    if frame_interval is not None:
        dt = check_positive("frame_interval", frame_interval)
        data["volumetric_rate"] = var((ux + vy) / dt, "volumetric strain rate epsilon_v / dt", "s-1")
        data["shear_rate"] = var(gamma / dt, "shear strain rate gamma_xy / dt", "s-1")
    coords = {ydim: displacement[ydim], xdim: displacement[xdim]}
    attrs = {"window_radius": int(window_radius), "equation": "eq:strain"}
    return xr.Dataset(data, coords=coords, attrs=attrs)
