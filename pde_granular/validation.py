"""Argument checks that fail early with a message naming the argument.

Every public entry point validates its inputs through these helpers so that a bad
value produces one clear error (what, where, what to do) instead of a NaN later.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = [
    "check_positive",
    "check_open_unit_interval",
    "check_finite_nonnegative_array",
    "check_bool_array",
]


def check_positive(name: str, value: Any, *, allow_zero: bool = False) -> float:
    """Return ``value`` as a float after checking that it is finite and positive."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"`{name}` must be a real number, got {value!r}") from None
    if not math.isfinite(number):
        raise ValueError(f"`{name}` must be finite, got {number}")
    if number < 0 or (number == 0 and not allow_zero):
        bound = "non-negative" if allow_zero else "positive"
        raise ValueError(f"`{name}` must be {bound}, got {number}")
    return number


def check_open_unit_interval(name: str, value: Any) -> np.ndarray | float:
    """Check that a porosity or solid fraction lies strictly between 0 and 1."""
    arr = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"`{name}` must be finite, got {value!r}")
    if np.any(arr <= 0) or np.any(arr >= 1):
        lo, hi = float(np.min(arr)), float(np.max(arr))
        raise ValueError(
            f"`{name}` must lie strictly between 0 and 1, got values in [{lo}, {hi}]"
        )
    return float(arr) if arr.ndim == 0 else arr


def check_finite_nonnegative_array(
    name: str, value: Any, shape: tuple[int, ...] | None = None, *, positive: bool = False
) -> np.ndarray:
    """Check a field of physical values (e.g. diffusivity) for shape, NaN and sign."""
    arr = np.asarray(value, dtype=float)
    if shape is not None and arr.shape != tuple(shape):
        raise ValueError(f"`{name}` must have shape {tuple(shape)}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"`{name}` contains NaN or infinite values")
    if positive and np.any(arr <= 0):
        raise ValueError(f"`{name}` must be positive everywhere, min is {arr.min()}")
    if np.any(arr < 0):
        raise ValueError(f"`{name}` must be non-negative, min is {arr.min()}")
    return arr


def check_bool_array(name: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    """Check that a channel mask is a boolean array of the expected shape."""
    arr = np.asarray(value)
    if arr.dtype != np.bool_:
        raise TypeError(
            f"`{name}` must be a boolean array (True = channel), got dtype {arr.dtype}; "
            "convert with `mask > 0` or use `segment_channel`"
        )
    if arr.shape != tuple(shape):
        raise ValueError(
            f"`{name}` must have the grid shape {tuple(shape)} ([x, y] like py-pde "
            f"data), got {arr.shape}; map image masks with `HeleShawCell.mask_from_image`"
        )
    return arr
