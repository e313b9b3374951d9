"""Calibration from the images: where the packing is in frame 0, hence the pixel size.

The packing of white beads is the bright part of frame 0; the cell's frame, the
inlet chamber and whatever lies beyond the outlet mesh are darker. The rows and
columns whose median grey value reaches half the packing's brightness bound the
packing (the longest run of such columns, so that a bright reflection on the frame
does not count as packing): its first column is the inlet line (x = 0). Each edge is
also located to a fraction of a pixel, where the median profile crosses the middle
between the packing's level and the outside's, and the cell's known length divided by the distance between the inlet and
the outlet edge is the pixel size along x (the width gives it along y). A scene
whose pixel size disagrees with that by more than a few per cent is stopped before
any work starts (:func:`calibrate_film`); frames larger than the packing are read
through its window (``FrameSource(path, region=...)``), so that the grid's x = 0
lies on the inlet line and the DIC's region of interest is the packing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["CalibrationError", "FilmCalibration", "PackingRegion", "calibrate_film",
           "packing_region", "pixel_size_from_image"]

# a row or column belongs to the packing when its median reaches this fraction of
# the packing's brightness (the 90th percentile of the row or column medians)
_LEVEL = 0.5


class CalibrationError(ValueError):
    """Frame 0 and the cell's dimensions or pixel size do not agree."""


@dataclass(frozen=True)
class PackingRegion:
    """The packing's bounding box in an image [px], stop indices exclusive, and its
    edges to a fraction of a pixel [px, pixel edges at integers: column ``c`` covers
    ``c .. c + 1``]."""

    row_start: int
    row_stop: int
    col_start: int
    col_stop: int
    #: top, bottom, inlet and outlet edges [px]: where the median profile crosses the
    #: middle between the packing's level and the outside's
    edges: tuple[float, float, float, float] | None = None

    @property
    def rows(self) -> int:
        """Height of the packing [px]."""
        return self.row_stop - self.row_start

    @property
    def cols(self) -> int:
        """Length of the packing along x (the flow) [px]."""
        return self.col_stop - self.col_start

    @property
    def shape(self) -> tuple[int, int]:
        """``(rows, cols)`` of the packing's window."""
        return self.rows, self.cols

    @property
    def inlet_col(self) -> int:
        """Image column of the inlet line (x = 0)."""
        return self.col_start

    @property
    def length_px(self) -> float:
        """Distance from the inlet line to the outlet edge [px], to a fraction of a
        pixel (the whole columns when the edges were not located)."""
        if self.edges is None:
            return float(self.cols)
        return self.edges[3] - self.edges[2]

    @property
    def width_px(self) -> float:
        """Distance between the packing's long sides [px]."""
        if self.edges is None:
            return float(self.rows)
        return self.edges[1] - self.edges[0]

    def is_whole(self, shape: tuple[int, int]) -> bool:
        """True when the packing fills an image of ``shape``."""
        return (self.row_start, self.col_start) == (0, 0) and (self.row_stop, self.col_stop) == tuple(shape)

    def slices(self) -> tuple[slice, slice]:
        """``image[region.slices()]`` crops an image to the packing."""
        return slice(self.row_start, self.row_stop), slice(self.col_start, self.col_stop)


def _longest_run(inside: np.ndarray) -> tuple[int, int]:
    """Start and stop (exclusive) of the longest run of True."""
    padded = np.concatenate([[False], inside, [False]]).astype(np.int8)
    change = np.flatnonzero(np.diff(padded))
    starts, stops = change[::2], change[1::2]
    best = int(np.argmax(stops - starts))
    return int(starts[best]), int(stops[best])


def _edge(profile: np.ndarray, inner: int, outer: int, packing: float) -> float:
    """Where ``profile`` crosses the middle between the packing's level and that of
    the outside, between the packing's pixel ``inner`` and the outside pixel
    ``outer`` next to it [px, pixel edges at integers]; linear between the pixel
    centres, which puts a sharp step on the pixel edge and a blurred one on its
    middle. The image border when there is no outside pixel."""
    if not 0 <= outer < profile.size:
        return 0.0 if outer < inner else float(profile.size)
    beyond = profile[:outer + 1] if outer < inner else profile[outer:]
    level = 0.5 * (packing + float(np.median(beyond)))
    a, b = float(profile[inner]), float(profile[outer])
    t = 0.5 if a == b else min(max((a - level) / (a - b), 0.0), 1.0)
    return inner + 0.5 + t * (outer - inner)


def _extent(profile: np.ndarray, what: str) -> tuple[int, int, float, float]:
    level = _LEVEL * float(np.percentile(profile, 90))
    inside = profile >= level
    if level <= 0 or not inside.any():
        raise ValueError(f"no bright packing found along the {what}: frame 0 is dark")
    start, stop = _longest_run(inside)
    packing = float(np.median(profile[start:stop]))
    return (start, stop, _edge(profile, start, start - 1, packing),
            _edge(profile, stop - 1, stop, packing))


def packing_region(frame) -> PackingRegion:
    """The bounding box of the bright packing in ``frame`` (frame 0 of a film).

    Parameters
    ----------
    frame : array_like (rows, cols)
        Grey values; the inlet is on the left (low columns).

    Returns
    -------
    PackingRegion
        Whole pixels whose median grey value reaches half the packing's, and the
        edges to a fraction of a pixel [px].

    Examples
    --------
    >>> image = np.full((8, 12), 30.0)            # the cell's dark frame
    >>> image[2:7, 3:11] = 200.0                  # the packing, inlet at column 3
    >>> region = packing_region(image)
    >>> region.slices(), region.length_px
    ((slice(2, 7, None), slice(3, 11, None)), 8.0)
    """
    image = np.asarray(frame, dtype=float)
    if image.ndim != 2 or min(image.shape) < 2:
        raise ValueError(f"frame 0 must be a 2-D image, got shape {image.shape}")
    # medians ignore the black tracers (about 10 % of a packing row or column)
    c0, c1, x0, x1 = _extent(np.median(image, axis=0), "columns")
    r0, r1, y0, y1 = _extent(np.median(image[:, c0:c1], axis=1), "rows")
    return PackingRegion(r0, r1, c0, c1, edges=(y0, y1, x0, x1))


def pixel_size_from_image(frame, length: float) -> float:
    """Pixel size along x [m/px]: the packing's known ``length`` [m] over the
    distance from its inlet line to its outlet edge in ``frame`` [px]."""
    if not length > 0:
        raise ValueError(f"`length` must be positive [m], got {length!r}")
    return float(length) / packing_region(frame).length_px


@dataclass(frozen=True)
class FilmCalibration:
    """Where the packing is in frame 0 and the pixel size that the image implies."""

    region: PackingRegion
    #: the pixel size the analysis uses [m/px]: the scene's, or the image's along x
    pixel_size: float
    #: the cell's length over the packing's length in the image [m/px]
    pixel_size_x: float
    #: the cell's width over the packing's width in the image [m/px]
    pixel_size_y: float


def calibrate_film(frame, length: float, width: float, pixel_size: float | None = None,
                   tolerance: float = 0.03) -> FilmCalibration:
    """The packing of frame 0 and the pixel size, checked against the cell.

    Parameters
    ----------
    frame : array_like (rows, cols)
        Frame 0 of the film.
    length, width : float
        The packing's length along the flow (x) and its width [m].
    pixel_size : float, optional
        The pixel size the scene gives [m/px]; None takes it from the image (the
        cell's length over the packing's length in px).
    tolerance : float
        Largest relative disagreement allowed between ``pixel_size`` and the image,
        and between the pixel size along x and along y (square pixels).

    Returns
    -------
    FilmCalibration

    Raises
    ------
    CalibrationError
        With every disagreement found, each with the numbers that show it.
    """
    region = packing_region(frame)
    along_x = float(length) / region.length_px
    along_y = float(width) / region.width_px
    used = along_x if pixel_size is None else float(pixel_size)
    problems = []
    if pixel_size is not None and abs(used / along_x - 1) > tolerance:
        problems.append(
            f"pixel_size = {used:.4g} m/px disagrees with the film: its packing spans "
            f"{region.length_px:.4g} px along x (columns {region.col_start}-"
            f"{region.col_stop - 1} of frame 0), so the cell's length {length} m gives "
            f"{along_x:.4g} m/px ({100 * (used / along_x - 1):+.1f} %, more than "
            f"{100 * tolerance:.0f} %)")
    if abs(along_y / along_x - 1) > tolerance:
        problems.append(
            f"the packing spans {region.width_px:.4g} x {region.length_px:.4g} px (rows "
            f"{region.row_start}-{region.row_stop - 1}, columns {region.col_start}-"
            f"{region.col_stop - 1} of frame 0): the cell's width {width} m gives "
            f"{along_y:.4g} m/px, its length {length} m gives {along_x:.4g} m/px "
            f"({100 * (along_y / along_x - 1):+.1f} %, more than {100 * tolerance:.0f} %)")
    if problems:
        raise CalibrationError("; ".join(problems))
    return FilmCalibration(region, used, along_x, along_y)
