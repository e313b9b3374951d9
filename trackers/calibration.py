"""Calibration from the images: where the packing is in frame 0, hence the pixel size.

The packing of white beads is the bright part of frame 0; the cell's walls, the
inlet wall and whatever lies beyond the outlet mesh are darker. The rows and columns
whose median grey value reaches half the packing's brightness bound the packing:
its first column is the inlet line (x = 0), and the cell's known length divided by
the number of packing columns is the pixel size along x. A scene whose pixel size
disagrees with that by more than a few per cent is stopped before any work starts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["PackingRegion", "packing_region", "pixel_size_from_image"]

# a row or column belongs to the packing when its median reaches this fraction of
# the packing's brightness (the 90th percentile of the row or column medians)
_LEVEL = 0.5


@dataclass(frozen=True)
class PackingRegion:
    """The packing's bounding box in an image [px], stop indices exclusive."""

    row_start: int
    row_stop: int
    col_start: int
    col_stop: int

    @property
    def rows(self) -> int:
        """Height of the packing [px]."""
        return self.row_stop - self.row_start

    @property
    def cols(self) -> int:
        """Length of the packing along x (the flow) [px]."""
        return self.col_stop - self.col_start

    @property
    def inlet_col(self) -> int:
        """Image column of the inlet line (x = 0)."""
        return self.col_start

    def is_whole(self, shape: tuple[int, int]) -> bool:
        """True when the packing fills an image of ``shape``."""
        return (self.row_start, self.col_start) == (0, 0) and (self.row_stop, self.col_stop) == tuple(shape)

    def slices(self) -> tuple[slice, slice]:
        """``image[region.slices()]`` crops an image to the packing."""
        return slice(self.row_start, self.row_stop), slice(self.col_start, self.col_stop)


def _extent(profile: np.ndarray, what: str) -> tuple[int, int]:
    level = _LEVEL * float(np.percentile(profile, 90))
    inside = np.flatnonzero(profile >= level)
    if level <= 0 or inside.size == 0:
        raise ValueError(f"no bright packing found along the {what}: frame 0 is dark")
    return int(inside[0]), int(inside[-1]) + 1


def packing_region(frame) -> PackingRegion:
    """The bounding box of the bright packing in ``frame`` (frame 0 of a film).

    Parameters
    ----------
    frame : array_like (rows, cols)
        Grey values; the inlet is on the left (low columns).

    Returns
    -------
    PackingRegion
    """
    image = np.asarray(frame, dtype=float)
    if image.ndim != 2 or min(image.shape) < 2:
        raise ValueError(f"frame 0 must be a 2-D image, got shape {image.shape}")
    # medians ignore the black tracers (about 10 % of a packing row or column)
    c0, c1 = _extent(np.median(image, axis=0), "columns")
    r0, r1 = _extent(np.median(image[:, c0:c1], axis=1), "rows")
    return PackingRegion(r0, r1, c0, c1)


def pixel_size_from_image(frame, length: float) -> float:
    """Pixel size along x [m/px]: the packing's known ``length`` [m] over its columns."""
    if not length > 0:
        raise ValueError(f"`length` must be positive [m], got {length!r}")
    return float(length) / packing_region(frame).cols
