"""Geometry of the air-channel pattern: tip, length, fingers and fractal dimension.

All functions take binary images in the camera layout ``[row, col] = [y, x]`` with
x (columns) the flow direction and the inlet at column 0; a py-pde grid mask
(``[x, y]``) is passed transposed (``mask.T``). Coordinates are metres.

Definitions
-----------
channel
    The 8-connected cluster(s) of channel pixels that touch the inlet column; air
    cannot reach a pocket that is not connected to the inlet, so isolated pixels
    (segmentation noise) are ignored.
tip
    The most advanced pixel of the channel (largest x); ties are resolved by the
    pixel closest to the centre line of the cell.
length
    Extent of the channel along x from the inlet face to the far edge of its tip
    pixel, ``(col_tip + 1) · dx``.
finger count
    Number of separate channel branches crossing the line ``x = x_tip − behind``
    (runs of channel pixels along that column). It counts the fingers competing
    near the tip, the quantity that screening reduces as the pattern grows.
fractal dimension
    Box-counting dimension: the slope of ``log N(s)`` against ``log m(s)``, where
    ``N(s)`` is the number of boxes of side ``s`` (px) containing channel and
    ``m(s) = ceil(E / s)`` the number of boxes across the pattern's extent ``E``
    (the longer side of its bounding box), on log-spaced box sizes between a lower
    size (a few px or a few finger widths) and a quarter of the pattern size, with
    the standard error of the slope. Counting against ``m`` instead of ``1/s``
    removes the bias of the partly filled last row and column of boxes when ``s``
    does not divide ``E`` (a filled square then gives exactly 2 and a line exactly
    1); against ``1/s`` a Sierpinski carpet comes out 0.04–0.09 too low.
tip jump (stick-slip event)
    In the compacted stage the paper sees "random and sudden jumps of channel
    growth" lasting 5–10 ms, in which the tips advance 3–5 mm (Fig. J). A jump is a
    frame at which the tip's advance over the next ``duration`` frames is at least
    ``min_advance`` and at least ``factor`` times the median advance over such
    windows in the stage searched (:func:`tip_jumps`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from skimage.measure import label

from pde_granular.validation import check_positive

__all__ = [
    "ChannelTip",
    "inlet_connected_channel",
    "channel_tip",
    "channel_length",
    "finger_count",
    "BoxCounting",
    "box_counting_dimension",
    "tip_jumps",
    "patterns_from_dataset",
]


def _as_mask(name: str, value) -> np.ndarray:
    arr = np.asarray(value)
    if arr.ndim != 2:
        raise ValueError(f"`{name}` must be a 2-D image [y, x], got shape {arr.shape}")
    if arr.dtype != np.bool_:
        raise TypeError(
            f"`{name}` must be a boolean image (True = channel), got dtype {arr.dtype}"
        )
    return arr


def _coords(name: str, value, size: int) -> np.ndarray:
    if value is None:
        return np.arange(size, dtype=float)
    arr = np.asarray(value, dtype=float)
    if arr.shape != (size,):
        raise ValueError(f"`{name}` must have {size} entries, got shape {arr.shape}")
    return arr


def inlet_connected_channel(channel_mask) -> np.ndarray:
    """Channel pixels 8-connected to the inlet column (column 0).

    Parameters
    ----------
    channel_mask : array_like of bool, shape (rows, cols)

    Returns
    -------
    numpy.ndarray of bool
    """
    mask = _as_mask("channel_mask", channel_mask)
    labels = label(mask, connectivity=2)
    keep = np.unique(labels[:, 0])
    keep = keep[keep > 0]
    return np.isin(labels, keep)


@dataclass(frozen=True)
class ChannelTip:
    """Position of the channel tip.

    Attributes
    ----------
    x, y : float
        Coordinates of the tip pixel centre [m] (NaN without a channel).
    col, row : int
        Its pixel indices (-1 without a channel).
    """

    x: float
    y: float
    col: int
    row: int


def channel_tip(channel_mask, x_coords=None, y_coords=None) -> ChannelTip:
    """Most advanced pixel of the inlet-connected channel.

    Parameters
    ----------
    channel_mask : array_like of bool, shape (rows, cols) = (ny, nx)
    x_coords, y_coords : array_like, optional
        Pixel-centre coordinates of columns and rows [m]; default pixel indices.

    Returns
    -------
    ChannelTip
    """
    channel = inlet_connected_channel(channel_mask)
    x = _coords("x_coords", x_coords, channel.shape[1])
    y = _coords("y_coords", y_coords, channel.shape[0])
    cols = np.flatnonzero(channel.any(axis=0))
    if cols.size == 0:
        return ChannelTip(float("nan"), float("nan"), -1, -1)
    col = int(cols[-1])
    rows = np.flatnonzero(channel[:, col])
    centre = 0.5 * (channel.shape[0] - 1)
    row = int(rows[np.argmin(np.abs(rows - centre))])
    return ChannelTip(float(x[col]), float(y[row]), col, row)


def channel_length(channel_mask, pixel_size: float = 1.0) -> float:
    """Length of the channel from the inlet face to the far edge of its tip [m].

    Parameters
    ----------
    channel_mask : array_like of bool, shape (rows, cols)
    pixel_size : float
        Size of a pixel along x [m] (default 1: result in px).

    Returns
    -------
    float
        ``(col_tip + 1) · pixel_size``; 0 without a channel.
    """
    pixel_size = check_positive("pixel_size", pixel_size)
    tip = channel_tip(channel_mask)
    return 0.0 if tip.col < 0 else (tip.col + 1) * pixel_size


def finger_count(channel_mask, behind: float = 10, pixel_size: float = 1.0) -> int:
    """Number of channel branches crossing the line ``behind`` the tip.

    Parameters
    ----------
    channel_mask : array_like of bool, shape (rows, cols)
    behind : float
        Distance of the counting line behind the tip, in the units of
        ``pixel_size`` (default 10 px).
    pixel_size : float
        Pixel size along x (1 = count in px; 0.7e-3 with ``behind`` in metres).

    Returns
    -------
    int
        Number of runs of channel pixels (connected along y) in the column
        ``behind`` the tip; 0 without a channel, and 0 when the line falls behind
        the inlet.
    """
    pixel_size = check_positive("pixel_size", pixel_size)
    behind = check_positive("behind", behind, allow_zero=True)
    channel = inlet_connected_channel(channel_mask)
    tip = channel_tip(channel)
    if tip.col < 0:
        return 0
    col = tip.col - int(round(behind / pixel_size))
    if col < 0:
        return 0
    line = channel[:, col].astype(np.int8)
    return int(np.count_nonzero(np.diff(np.concatenate([[0], line])) == 1))


@dataclass(frozen=True)
class BoxCounting:
    """Result of a box-counting fit.

    Attributes
    ----------
    dimension : float
        Fitted box-counting (fractal) dimension.
    dimension_error : float
        Standard error of the slope from the fit residuals.
    box_sizes : numpy.ndarray
        Box sides used [px].
    counts : numpy.ndarray
        Number of occupied boxes per size.
    """

    dimension: float
    dimension_error: float
    box_sizes: np.ndarray
    counts: np.ndarray


def _box_count(pattern: np.ndarray, size: int) -> int:
    rows, cols = pattern.shape
    pr, pc = -rows % size, -cols % size
    padded = np.pad(pattern, ((0, pr), (0, pc)), constant_values=False)
    r, c = padded.shape
    return int(padded.reshape(r // size, size, c // size, size).any(axis=(1, 3)).sum())


def box_counting_dimension(
    pattern, min_size: float = 2, max_size: float | None = None, n_sizes: int = 20
) -> BoxCounting:
    """Fractal dimension of a binary pattern by box counting.

    Parameters
    ----------
    pattern : array_like of bool, shape (rows, cols)
        True on the pattern (e.g. the channel).
    min_size : float
        Smallest box side [px]; a few px, or a few finger widths for a channel
        pattern, to stay above the pixel and finger-width scales.
    max_size : float, optional
        Largest box side [px]; default a quarter of the pattern size (the larger
        side of its bounding box), above which too few boxes remain.
    n_sizes : int
        Number of log-spaced box sizes (duplicates after rounding are dropped).

    Returns
    -------
    BoxCounting
        Dimension, its standard error and the ``(size, count)`` data. The box grid
        is anchored at the corner of the pattern's bounding box.

    Notes
    -----
    Accuracy on exact fractals with the defaults: within 0.02 of log 3/log 2 for a
    1024 px Sierpinski triangle and of log 8/log 3 for a 729 px Sierpinski carpet.
    A compact shape with an elongated bounding box keeps an edge bias (a filled
    1:3 rectangle gives about 1.95), because only the longer side enters ``m``.

    Examples
    --------
    >>> round(box_counting_dimension(np.ones((256, 256), dtype=bool)).dimension, 3)  # a square
    2.0
    >>> round(box_counting_dimension(np.eye(256, dtype=bool)).dimension, 3)          # a line
    1.0
    """
    mask = _as_mask("pattern", pattern)
    if not mask.any():
        raise ValueError("`pattern` is empty: no True pixel to count")
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    crop = mask[rows[0]: rows[-1] + 1, cols[0]: cols[-1] + 1]
    extent = max(crop.shape)
    min_size = check_positive("min_size", min_size)
    max_size = extent / 4 if max_size is None else check_positive("max_size", max_size)
    if max_size <= min_size:
        raise ValueError(
            f"box sizes need `max_size` > `min_size`, got {max_size} <= {min_size}; the "
            f"pattern spans only {extent} px"
        )
    sizes = np.unique(np.round(np.geomspace(min_size, max_size, int(n_sizes))).astype(int))
    sizes = sizes[sizes >= 1]
    if sizes.size < 3:
        raise ValueError(
            f"only {sizes.size} distinct box sizes between {min_size} and {max_size} px; "
            "widen the range or raise `n_sizes`"
        )
    counts = np.array([_box_count(crop, int(s)) for s in sizes])
    # boxes across the extent; see the module notes on why not log(1/s)
    xs = np.log(np.ceil(extent / sizes))
    ys = np.log(counts)
    design = np.column_stack([xs, np.ones_like(xs)])
    coef, *_ = np.linalg.lstsq(design, ys, rcond=None)
    resid = ys - design @ coef
    dof = max(xs.size - 2, 1)
    cov = float(resid @ resid) / dof * np.linalg.inv(design.T @ design)
    return BoxCounting(float(coef[0]), float(math.sqrt(cov[0, 0])), sizes, counts)


def tip_jumps(tip_x, times, *, start_time: float | None = None, duration: int = 5,
              min_advance: float = 3e-3, factor: float = 3.0) -> np.ndarray:
    """Frames at which the channel tip jumps ahead: stick-slip events (paper Fig. J).

    Parameters
    ----------
    tip_x : array_like
        Position of the most advanced tip per frame [m] (NaN without a channel).
    times : array_like
        Frame times [s], increasing.
    start_time : float, optional
        Search only frames at or after this time [s], e.g. ``t_c`` for the compacted
        stage; default the whole run.
    duration : int
        Frames over which an event's advance is counted (paper: events last 5–10 ms,
        so 5 frames at 1 ms).
    min_advance : float
        Smallest advance over ``duration`` frames that counts as a jump [m] (paper:
        tips advance 3–5 mm in an event).
    factor : float
        The advance must also exceed ``factor`` times the median advance over
        ``duration`` frames in the searched stage (a jump is sudden against the
        stage's creep).

    Returns
    -------
    numpy.ndarray of int
        Frame indices of the events, largest advance first; each is the frame before
        the largest single-frame step of its window, and no two events lie within
        ``duration`` frames of each other (greedy by size).

    Examples
    --------
    A tip creeping 0.1 mm per frame that jumps 4 mm between frames 30 and 31 and
    5 mm between frames 60 and 61:

    >>> t = np.arange(100) * 1e-3
    >>> tip = 0.3 + 1e-4 * np.arange(100) + 4e-3 * (np.arange(100) > 30) + 5e-3 * (np.arange(100) > 60)
    >>> tip_jumps(tip, t, duration=1).tolist()
    [60, 30]
    """
    tip = np.asarray(tip_x, dtype=float)
    times = np.asarray(times, dtype=float)
    if tip.shape != times.shape or tip.ndim != 1:
        raise ValueError("`tip_x` and `times` must be 1-D arrays of equal length")
    duration = int(duration)
    if duration < 1:
        raise ValueError(f"`duration` must be at least one frame, got {duration}")
    check_positive("min_advance", min_advance)
    # a tip does not retreat: the running maximum removes segmentation flicker
    reach = np.fmax.accumulate(np.nan_to_num(tip, nan=-np.inf))
    first = 0 if start_time is None else int(np.searchsorted(times, start_time))
    if times.size - first <= duration:
        return np.zeros(0, dtype=int)
    frames = np.arange(first, times.size - duration)
    advance = reach[frames + duration] - reach[frames]
    advance = np.where(np.isfinite(advance), advance, 0.0)
    limit = max(min_advance, factor * float(np.median(advance)))
    order = np.argsort(-advance, kind="stable")
    taken: list[int] = []
    for i in order:
        if advance[i] < limit:
            break
        # within the window, the frame before its largest single step
        k0 = int(frames[i])
        k = k0 + int(np.argmax(np.diff(reach[k0: k0 + duration + 1])))
        if all(abs(k - j) > duration for j in taken):
            taken.append(k)
    return np.asarray(taken, dtype=int)


def patterns_from_dataset(pressure_ds, *, behind: float = 0.02, min_size: float = 2,
                          n_sizes: int = 20):
    """Tip, length, finger count and fractal dimension of every stored channel mask.

    Parameters
    ----------
    pressure_ds : xarray.Dataset
        Pressure file with ``channel_mask`` on dims ``(time, x, y)`` (grid layout,
        coordinates in m).
    behind : float
        Distance of the finger-counting line behind the tip [m].
    min_size : float
        Smallest box side for the box counting [grid cells].
    n_sizes : int
        Number of box sizes.

    Returns
    -------
    xarray.Dataset
        On ``time``: ``tip_x``, ``tip_y``, ``channel_length`` (m), ``finger_count``
        (1), ``fractal_dimension`` and ``fractal_dimension_error`` (1; NaN while the
        channel is too small for at least 3 box sizes below a quarter of its size)
        and the fit range ``box_size_min``, ``box_size_max`` (m).
    """
    import xarray as xr

    if "channel_mask" not in pressure_ds:
        raise KeyError(
            f"the dataset has no `channel_mask`; found {sorted(pressure_ds.data_vars)}"
        )
    x = np.asarray(pressure_ds["x"], dtype=float)
    y = np.asarray(pressure_ds["y"], dtype=float)
    dx = float(x[1] - x[0]) if x.size > 1 else 1.0
    masks = pressure_ds["channel_mask"].transpose("time", "y", "x").values.astype(bool)
    n = masks.shape[0]
    out = {k: np.full(n, np.nan) for k in ("tip_x", "tip_y", "channel_length",
                                           "finger_count", "fractal_dimension",
                                           "fractal_dimension_error", "box_size_min",
                                           "box_size_max")}
    for k, mask in enumerate(masks):
        channel = inlet_connected_channel(mask)
        tip = channel_tip(channel, x, y)
        out["tip_x"][k], out["tip_y"][k] = tip.x, tip.y
        out["channel_length"][k] = channel_length(channel, dx)
        out["finger_count"][k] = finger_count(channel, behind, dx)
        if channel.any():
            try:
                box = box_counting_dimension(channel, min_size, n_sizes=n_sizes)
            except ValueError:
                continue  # too small to count over a range of box sizes
            out["fractal_dimension"][k] = box.dimension
            out["fractal_dimension_error"][k] = box.dimension_error
            out["box_size_min"][k] = box.box_sizes[0] * dx
            out["box_size_max"][k] = box.box_sizes[-1] * dx
    meta = {
        "tip_x": ("m", "x of the channel tip"),
        "tip_y": ("m", "y of the channel tip"),
        "channel_length": ("m", "channel length from the inlet face"),
        "finger_count": ("1", "channel branches crossing the line behind the tip"),
        "fractal_dimension": ("1", "box-counting dimension of the channel"),
        "fractal_dimension_error": ("1", "standard error of the box-counting dimension"),
        "box_size_min": ("m", "smallest box side of the box-counting fit"),
        "box_size_max": ("m", "largest box side of the box-counting fit"),
    }
    data = {k: ("time", out[k], {"units": u, "long_name": ln}) for k, (u, ln) in meta.items()}
    return xr.Dataset(data, coords={"time": pressure_ds["time"]},
                      attrs={"finger_line_behind_tip": behind})
