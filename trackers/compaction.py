"""Compacted zone of the packing from total DIC displacements (paper appendix A2).

The compacted (mobilised) zone is where the beads have moved significantly since the
start of injection. Following appendix A2 of the paper, the total displacement
magnitude is thresholded (default 1/10 px = 70 µm at 0.7 mm/px), the binary image
is closed morphologically with a disk (every pixel within the radius of a white
pixel becomes white, then every pixel within the radius of a black pixel becomes
black; paper: 1 cm) and only the largest connected cluster is kept. Its most
advanced point along the flow direction x is the *compaction front* (placed between
grid points where the displacement crosses the threshold, see :func:`front_depth`);
the first time the front reaches the outlet is the compaction time ``t_c``.

The DIC sees the outlet only through its subsets: the last subset centre lies one
subset radius ``r`` inside the image (a subset needs its whole footprint), and the
Lagrangian total displacement of a point is lost (NaN) once its material has moved
past the last subset centre, which the compacted beads at the outlet do. A zone that
has reached the outlet therefore stops at the last column that still has data, and a
criterion "front at the last DIC column" is never met (``t_c`` was NaN in every
virtual run). Here the front has reached the outlet when it lies within half a point
spacing of the DIC's *outlet edge*: the last column with data in that frame, but no
more than one subset radius before the last DIC column (:func:`outlet_edge`), so a
view cut short by failed subsets is not taken for the outlet. ``t_c`` is thus the
time the zone reaches the outlet as far as the DIC sees it, at most
``(length − edge) / front speed`` early (a few ms at 1.5–10 m/s).
"""

from __future__ import annotations

import math

import numpy as np
import xarray as xr
from skimage.measure import label
from skimage.morphology import isotropic_dilation, isotropic_erosion

from pde_granular.io.schema import SUBSET_X, SUBSET_Y, subset_dims
from pde_granular.validation import check_positive

__all__ = [
    "compacted_zone",
    "front_depth",
    "zone_area",
    "front_speed",
    "mean_front_speed",
    "compaction_time",
    "subset_footprint",
    "outlet_edge",
    "compaction_from_dataset",
    "check_metres",
    "check_total_displacement",
]

#: paper's displacement threshold: one tenth of a 0.7 mm pixel [m]
DISPLACEMENT_THRESHOLD = 70e-6
#: paper's closing radius [m]
CLOSING_RADIUS = 0.01
#: paper's camera scale [m/px]
PIXEL_SIZE = 0.7e-3


def _as_image(name: str, value) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim != 2:
        raise ValueError(f"`{name}` must be a 2-D image [y, x], got shape {arr.shape}")
    return arr


def _as_coords(name: str, value, size: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim != 1 or arr.size != size:
        raise ValueError(
            f"`{name}` must be a 1-D array of {size} coordinates (one per image column), "
            f"got shape {arr.shape}"
        )
    return arr


def compacted_zone(
    total_displacement_magnitude,
    threshold: float = DISPLACEMENT_THRESHOLD,
    closing_radius_px: float = CLOSING_RADIUS / PIXEL_SIZE,
) -> np.ndarray:
    """Binary image of the compacted zone (paper appendix A2).

    Parameters
    ----------
    total_displacement_magnitude : array_like, shape (rows, cols) = (ny, nx)
        ``|u_total|`` since the start of injection, in the same units as
        ``threshold`` (normally metres). NaN (no correlation, e.g. in the channel)
        counts as not displaced before the closing.
    threshold : float
        Displacement above which a point counts as moved (paper: 70 µm, 1/10 px).
    closing_radius_px : float
        Radius of the closing disk in image points (paper: 1 cm, about 14.3 px at
        0.7 mm/px; on a DIC grid of step 3 px, 1 cm is about 4.8 points). Zero
        skips the closing. Non-integer radii are honoured exactly: the closing uses
        Euclidean distances, not a digitised structuring element.

    Returns
    -------
    numpy.ndarray of bool, shape (rows, cols)
        True inside the largest connected (8-neighbour) cluster after closing; all
        False when nothing moved.

    Notes
    -----
    The image is padded with not-displaced points before the closing, so the region
    outside the field of view is treated as empty and a zone touching the inlet
    keeps its edge.

    Examples
    --------
    >>> yy, xx = np.mgrid[0:20, 0:30]
    >>> moved = np.where(xx < 12, 1e-3, 0.0)     # 1 mm in the first 12 columns [m]
    >>> zone = compacted_zone(moved, threshold=70e-6, closing_radius_px=2)
    >>> int(zone.sum()), bool(zone[:, :12].all()), bool(zone[:, 12:].any())
    (240, True, False)
    """
    mag = _as_image("total_displacement_magnitude", total_displacement_magnitude)
    threshold = check_positive("threshold", threshold)
    radius = check_positive("closing_radius_px", closing_radius_px, allow_zero=True)
    moved = np.nan_to_num(mag, nan=-np.inf) > threshold
    if radius > 0:
        pad = int(math.ceil(radius)) + 2
        padded = np.pad(moved, pad, constant_values=False)
        closed = isotropic_erosion(isotropic_dilation(padded, radius), radius)
        moved = closed[pad:-pad, pad:-pad]
    labels = label(moved, connectivity=2)
    if labels.max() == 0:
        return np.zeros(moved.shape, dtype=bool)
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    return labels == int(np.argmax(sizes))


def front_depth(zone, x_coords, magnitude=None, threshold: float | None = None) -> float:
    """Depth of the most advanced point of a zone along the flow [m].

    Parameters
    ----------
    zone : array_like of bool, shape (rows, cols) = (ny, nx)
        Binary image, e.g. from :func:`compacted_zone`.
    x_coords : array_like, shape (cols,)
        x of the column centres [m], x = 0 at the inlet.
    magnitude : array_like, shape (rows, cols), optional
        The displacement magnitude the zone was thresholded from. When given, the
        front is placed between grid points: in every row, where the displacement
        falls through ``threshold`` between the zone's last point and the next one,
        the crossing is interpolated linearly. Without it the front sits on the
        column centres, i.e. it is quantised to the grid step.
    threshold : float, optional
        The threshold of :func:`compacted_zone`; required with ``magnitude``.

    Returns
    -------
    float
        Largest ``x`` of the zone [m]; NaN for an empty zone.

    Notes
    -----
    The interpolation is the usual sub-grid edge localisation. On the column centres
    alone the front moves in steps of the DIC grid (4 mm in the default scene, 2.1 mm
    at the paper's 3 px of 0.7 mm), a sizeable part of a 1 cm accuracy. Points the
    closing added below the threshold are not interpolated (they sit on their column
    centre).
    """
    zone = np.asarray(zone, dtype=bool)
    if zone.ndim != 2:
        raise ValueError(f"`zone` must be a 2-D image [y, x], got shape {zone.shape}")
    x = _as_coords("x_coords", x_coords, zone.shape[1])
    rows = np.flatnonzero(zone.any(axis=1))
    if rows.size == 0:
        return float("nan")
    # last zone column of every row that has one
    last = zone.shape[1] - 1 - np.argmax(zone[rows, ::-1], axis=1)
    depth = x[last]
    if magnitude is None:
        return float(np.max(depth))
    if threshold is None:
        raise ValueError("front_depth: `threshold` is required with `magnitude`")
    threshold = check_positive("threshold", threshold)
    mag = _as_image("magnitude", magnitude)
    if mag.shape != zone.shape:
        raise ValueError(f"`magnitude` has shape {mag.shape}, the zone {zone.shape}")
    inner = last < zone.shape[1] - 1
    r, c = rows[inner], last[inner]
    m0, m1 = mag[r, c], mag[r, c + 1]
    crossing = np.isfinite(m0) & np.isfinite(m1) & (m0 > threshold) & (m1 <= threshold)
    frac = np.where(crossing, (m0 - threshold) / np.where(crossing, m0 - m1, 1.0), 0.0)
    depth[inner] = x[c] + frac * (x[c + 1] - x[c])
    return float(np.max(depth))


def zone_area(zone, spacing) -> float:
    """Area of a zone [m²].

    Parameters
    ----------
    zone : array_like of bool, shape (rows, cols)
    spacing : float or (float, float)
        Point spacing [m]; a pair is ``(dx, dy)``.
    """
    zone = np.asarray(zone, dtype=bool)
    if np.ndim(spacing) == 0:
        dx = dy = check_positive("spacing", spacing)
    else:
        dx, dy = (check_positive("spacing", s) for s in spacing)
    return float(zone.sum()) * dx * dy


def _series(front, times) -> tuple[np.ndarray, np.ndarray]:
    front = np.asarray(front, dtype=float)
    times = np.asarray(times, dtype=float)
    if front.ndim != 1 or front.shape != times.shape:
        raise ValueError(
            f"`front` and `times` must be 1-D arrays of equal length, got shapes "
            f"{front.shape} and {times.shape}"
        )
    if times.size > 1 and np.any(np.diff(times) <= 0):
        raise ValueError("`times` must increase strictly")
    return front, times


def front_speed(front, times) -> np.ndarray:
    """Instantaneous front speed ``d front / dt`` [m/s] by central differences.

    One-sided differences at the ends and next to missing (NaN) fronts; NaN where the
    front or both neighbours are missing.
    """
    front, times = _series(front, times)
    n = front.size
    speed = np.full(n, np.nan)
    for k in range(n):
        if not np.isfinite(front[k]):
            continue
        lo = k - 1 if k > 0 and np.isfinite(front[k - 1]) else k
        hi = k + 1 if k < n - 1 and np.isfinite(front[k + 1]) else k
        if hi > lo:
            speed[k] = (front[hi] - front[lo]) / (times[hi] - times[lo])
    return speed


def mean_front_speed(front, times, t_start=None, t_end=None) -> tuple[float, float]:
    """Least-squares mean front speed and its standard error [m/s].

    The paper quotes front speeds (1.5–10 m/s) as slopes of the front against time;
    this fits a straight line to the finite fronts with ``t_start <= t <= t_end``.

    Returns
    -------
    (speed, speed_error) : tuple of float
        NaN when fewer than 3 finite points lie in the window.
    """
    front, times = _series(front, times)
    ok = np.isfinite(front)
    if t_start is not None:
        ok &= times >= t_start
    if t_end is not None:
        ok &= times <= t_end
    if ok.sum() < 3:
        return float("nan"), float("nan")
    t, f = times[ok], front[ok]
    design = np.column_stack([t, np.ones_like(t)])
    coef, *_ = np.linalg.lstsq(design, f, rcond=None)
    resid = f - design @ coef
    sigma2 = float(resid @ resid) / (t.size - 2)
    cov = sigma2 * np.linalg.inv(design.T @ design)
    return float(coef[0]), float(math.sqrt(cov[0, 0]))


def compaction_time(front, times, outlet_x: float, tolerance: float = 0.0) -> float:
    """Compaction time ``t_c``: first time the front reaches the outlet [s].

    Parameters
    ----------
    front : array_like
        Front depth per frame [m] (NaN where there is no zone).
    times : array_like
        Frame times [s], strictly increasing.
    outlet_x : float or array_like
        x position counted as the outlet [m], one value or one per frame. With DIC
        data the outlet edge of each frame (:func:`outlet_edge`), since subsets
        cannot reach the wall (module notes).
    tolerance : float
        The front counts as arrived when ``front >= outlet_x - tolerance`` [m]
        (with DIC data half a point spacing).

    Returns
    -------
    float
        Time of the first frame satisfying the criterion (no interpolation between
        frames, so it is resolved to one frame interval); NaN if never reached.

    Examples
    --------
    A front at 2 m/s and an outlet edge at 0.665 m, reached after 332.5 ms:

    >>> times = np.arange(1, 400) * 1e-3
    >>> round(compaction_time(2.0 * times, times, 0.665), 4)
    0.333
    """
    front, times = _series(front, times)
    outlet = np.broadcast_to(np.asarray(outlet_x, dtype=float), front.shape)
    if np.any(~(outlet > 0)):
        raise ValueError(f"`outlet_x` must be positive, got {outlet_x!r}")
    tolerance = check_positive("tolerance", tolerance, allow_zero=True)
    reached = np.flatnonzero(np.nan_to_num(front, nan=-np.inf) >= outlet - tolerance)
    return float(times[reached[0]]) if reached.size else float("nan")


def subset_footprint(dic_ds, default: float | None = None) -> float:
    """Radius of the DIC subsets [m], from a DIC file's or result's attributes.

    Parameters
    ----------
    dic_ds : xarray.Dataset
        With ``subset_radius_px`` and ``pixel_size_m`` (or ``pixel_size``) [m/px]
        among its attributes, as ``dic.nc`` has them.
    default : float, optional
        Returned when the attributes are missing [m]; without it that is an error.

    Examples
    --------
    >>> import xarray as xr
    >>> round(subset_footprint(xr.Dataset(attrs={"subset_radius_px": 20, "pixel_size_m": 0.7e-3})), 6)
    0.014
    """
    attrs = getattr(dic_ds, "attrs", {})
    radius = attrs.get("subset_radius_px")
    pixel = attrs.get("pixel_size_m", attrs.get("pixel_size"))
    if radius is None or pixel is None:
        if default is None:
            raise KeyError("the DIC data lack `subset_radius_px` and `pixel_size_m`; pass "
                           "the subset radius in metres (`footprint`)")
        return float(default)
    return check_positive("subset radius", float(radius) * float(pixel))


def outlet_edge(magnitude, x_coords, footprint: float) -> float:
    """The DIC's outlet edge in one frame: the last column with data [m].

    Parameters
    ----------
    magnitude : array_like, shape (rows, cols)
        Total displacement magnitude of the frame (NaN where lost).
    x_coords : array_like, shape (cols,)
        Column positions [m], increasing towards the outlet.
    footprint : float
        Subset radius [m]: the edge is never placed more than this before the last
        column.

    Returns
    -------
    float
        ``max(x of the last column with a finite value, x_last − footprint)``.

    Examples
    --------
    >>> mag = np.ones((3, 6)); mag[:, -2:] = np.nan          # two columns lost
    >>> x = np.arange(6) * 0.004
    >>> round(outlet_edge(mag, x, 0.015), 6), round(outlet_edge(mag, x, 0.002), 6)
    (0.012, 0.018)
    """
    x = _as_coords("x_coords", x_coords, np.shape(magnitude)[1])
    with_data = np.flatnonzero(np.isfinite(np.asarray(magnitude, dtype=float)).any(axis=0))
    last = float(x[with_data[-1]]) if with_data.size else float(x[0])
    return max(last, float(x[-1]) - check_positive("footprint", footprint, allow_zero=True))


def check_metres(ds, names=("u_total", "v_total", "x", "y", SUBSET_X, SUBSET_Y)) -> None:
    """Raise when displacements or coordinates are labelled in pixels.

    The threshold and closing radius are metres; pixel data would be compared with
    them silently and give a meaningless zone.
    """
    for name in names:
        if name in ds.variables and ds[name].attrs.get("units", "m") in ("px", "pixel", "pixels"):
            raise ValueError(
                f"`{name}` is in pixels (units 'px'); the compacted zone needs metres: "
                "multiply displacements and coordinates by the pixel size (m/px) first"
            )


def _spacing(coord: np.ndarray, name: str) -> float:
    if coord.size < 2:
        raise ValueError(f"coordinate `{name}` needs at least 2 points")
    steps = np.diff(coord)
    if np.any(steps <= 0) or np.ptp(steps) > 1e-6 * abs(steps.mean()):
        raise ValueError(f"coordinate `{name}` must be uniformly increasing")
    return float(steps.mean())


def check_total_displacement(ds) -> None:
    """Raise unless ``ds`` holds ``u_total`` and ``v_total`` on coordinates in metres."""
    for name in ("u_total", "v_total"):
        if name not in ds:
            raise KeyError(
                f"the DIC result has no `{name}` (total displacement, m); found "
                f"{sorted(ds.data_vars)}"
            )
    check_metres(ds)


def compaction_from_dataset(
    dic_ds: xr.Dataset,
    threshold: float = DISPLACEMENT_THRESHOLD,
    closing_radius: float = CLOSING_RADIUS,
    outlet_x: float | None = None,
    footprint: float | None = None,
) -> xr.Dataset:
    """Compacted zone, front, area, speed and ``t_c`` for every frame of a DIC file.

    Parameters
    ----------
    dic_ds : xarray.Dataset
        DIC results with ``u_total``, ``v_total`` [m] on dims ``(time, y_subset,
        x_subset)`` (a ``dic.nc``) or ``(time, y, x)``, coordinates in metres.
    threshold : float
        Displacement threshold [m].
    closing_radius : float
        Closing radius [m], converted to points with the x spacing of the DIC grid.
    outlet_x : float, optional
        Position counted as the outlet [m]; default the last DIC column.
    footprint : float, optional
        Subset radius [m], which bounds how far the outlet edge may lie before the
        last column (:func:`outlet_edge`, module notes). Default from the file's
        attributes (:func:`subset_footprint`), else half a point spacing.

    Returns
    -------
    xarray.Dataset
        ``compacted_zone`` (time and the input's two subset dims) int8, ``front_depth`` (time) m,
        ``zone_area`` (time) m2, ``front_speed`` (time) m s-1 and the attributes
        ``compaction_time`` [s] (NaN if the outlet was not reached),
        ``outlet_x``, ``footprint`` [m]; ``outlet_edge`` (time) m, the outlet as
        the DIC sees it in each frame.
    """
    check_total_displacement(dic_ds)
    ydim, xdim = subset_dims(dic_ds)
    x = np.asarray(dic_ds[xdim], dtype=float)
    y = np.asarray(dic_ds[ydim], dtype=float)
    dx, dy = _spacing(x, xdim), _spacing(y, ydim)
    radius_px = check_positive("closing_radius", closing_radius, allow_zero=True) / dx
    u = dic_ds["u_total"].transpose("time", ydim, xdim).values
    v = dic_ds["v_total"].transpose("time", ydim, xdim).values
    times = np.asarray(dic_ds["time"], dtype=float)
    zones = np.zeros(u.shape, dtype=np.int8)
    fronts = np.full(times.size, np.nan)
    areas = np.zeros(times.size)
    edges = np.full(times.size, np.nan)
    footprint = subset_footprint(dic_ds, 0.5 * dx) if footprint is None else footprint
    for k in range(times.size):
        magnitude = np.hypot(u[k], v[k])
        zone = compacted_zone(magnitude, threshold, radius_px)
        zones[k] = zone
        fronts[k] = front_depth(zone, x, magnitude, threshold)
        areas[k] = zone_area(zone, (dx, dy))
        edges[k] = outlet_edge(magnitude, x, footprint)
    outlet = float(x[-1]) if outlet_x is None else outlet_x
    edge = edges if outlet_x is None else np.full(times.size, float(outlet_x))
    t_c = compaction_time(fronts, times, edge, tolerance=0.5 * dx)
    speed = front_speed(fronts, times) if times.size > 1 else np.full(times.size, np.nan)
    ds = xr.Dataset(
        {
            "compacted_zone": (("time", ydim, xdim), zones, {
                "units": "1", "long_name": "compacted zone (1 = inside)"}),
            "front_depth": ("time", fronts, {
                "units": "m", "long_name": "depth of the compaction front"}),
            "zone_area": ("time", areas, {
                "units": "m2", "long_name": "area of the compacted zone"}),
            "front_speed": ("time", speed, {
                "units": "m s-1", "long_name": "speed of the compaction front"}),
            "outlet_edge": ("time", edge, {
                "units": "m", "long_name": "outlet as the DIC sees it (last column with data)"}),
        },
        coords={"time": ("time", times, {"units": "s"}),
                ydim: (ydim, y, {"units": "m"}), xdim: (xdim, x, {"units": "m"})},
        attrs={"compaction_time": t_c, "displacement_threshold": threshold,
               "closing_radius": closing_radius, "outlet_x": outlet,
               "footprint": footprint},
    )
    return ds
