"""Channel segmentation: air channels are dark where the packing used to be bright.

A pixel belongs to the channel when its grey value has fallen below ``threshold``
times its value in the first frame (paper: 30 %). The per-pixel ratio cancels the
uneven illumination and bead colour of the initial packing.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from pde_granular.validation import check_positive

__all__ = ["segment_channel", "channel_area"]


def _as_image(value, name: str) -> np.ndarray:
    arr = np.asarray(value)
    if arr.ndim != 2:
        raise ValueError(f"`{name}` must be a 2-D image [row, col], got shape {arr.shape}")
    if arr.dtype == np.bool_ or not np.issubdtype(arr.dtype, np.number) or np.iscomplexobj(arr):
        raise TypeError(f"`{name}` must be a real numeric grey-value image, got dtype {arr.dtype}")
    out = arr.astype(np.float64)
    if not np.all(np.isfinite(out)):
        raise ValueError(
            f"`{name}` contains {int(np.count_nonzero(~np.isfinite(out)))} NaN or "
            "infinite pixels"
        )
    return out


def segment_channel(
    frame,
    initial_frame,
    threshold: float = 0.3,
    *,
    min_size: int = 0,
    inlet_connected: bool = False,
) -> np.ndarray:
    """Binary channel image: True where ``frame < threshold · initial_frame``.

    Parameters
    ----------
    frame, initial_frame : array_like (rows, cols)
        Current and first grey-value images ``[row, col] = [y, x]``, same shape and
        dtype. The initial frame must be positive wherever the ratio is evaluated.
    threshold : float
        Fraction of the initial brightness below which a pixel counts as channel.
    min_size : int
        Remove connected channel pieces smaller than this many pixels (8-connected).
    inlet_connected : bool
        Keep only channel connected to the inlet, image column 0 (x = 0).

    Returns
    -------
    ndarray of bool (rows, cols)

    Examples
    --------
    >>> initial = np.full((4, 6), 200.0)            # the packing before injection
    >>> frame = initial.copy()
    >>> frame[1:3, :3] = 40.0                       # a channel from the inlet, 20 % as bright
    >>> segment_channel(frame, initial).astype(int)
    array([[0, 0, 0, 0, 0, 0],
           [1, 1, 1, 0, 0, 0],
           [1, 1, 1, 0, 0, 0],
           [0, 0, 0, 0, 0, 0]])
    """
    f0 = np.asarray(initial_frame)
    f1 = np.asarray(frame)
    if f0.shape != f1.shape:
        raise ValueError(
            f"`frame` and `initial_frame` must have the same shape, got {f1.shape} and {f0.shape}"
        )
    if f0.dtype != f1.dtype:
        raise TypeError(
            f"`frame` and `initial_frame` must have the same dtype, got {f1.dtype} and {f0.dtype}"
        )
    cur = _as_image(f1, "frame")
    ref = _as_image(f0, "initial_frame")
    thr = check_positive("threshold", threshold)
    if thr >= 1:
        raise ValueError(f"`threshold` must lie in (0, 1), got {thr}")
    if np.any(ref <= 0):
        n_bad = int(np.count_nonzero(ref <= 0))
        raise ValueError(
            f"`initial_frame` has {n_bad} pixels <= 0, where the brightness ratio is "
            "meaningless; subtract a smaller dark level or mask those pixels first"
        )
    mask = cur < thr * ref
    size = int(min_size)
    if size < 0 or size != min_size:
        raise ValueError(f"`min_size` must be a non-negative integer [px], got {min_size!r}")
    if size > 1 or inlet_connected:
        labels, n = ndimage.label(mask, structure=np.ones((3, 3), dtype=bool))
        if n:
            keep = np.ones(n + 1, dtype=bool)
            keep[0] = False
            if size > 1:
                counts = np.bincount(labels.ravel(), minlength=n + 1)
                keep &= counts >= size
            if inlet_connected:
                at_inlet = np.zeros(n + 1, dtype=bool)
                at_inlet[np.unique(labels[:, 0])] = True
                keep &= at_inlet
            mask = keep[labels]
    return mask


def channel_area(mask, pixel_size: float) -> float:
    """Area of the channel [m²]: number of True pixels times ``pixel_size²``.

    Parameters
    ----------
    mask : array_like of bool
    pixel_size : float
        [m/px].

    Examples
    --------
    >>> round(channel_area(np.ones((20, 50), dtype=bool), 0.7e-3), 10)   # 1000 px [m²]
    0.00049
    """
    arr = np.asarray(mask)
    if arr.dtype != np.bool_:
        raise TypeError(f"`mask` must be boolean (True = channel), got dtype {arr.dtype}")
    ps = check_positive("pixel_size", pixel_size)
    return float(np.count_nonzero(arr)) * ps * ps
