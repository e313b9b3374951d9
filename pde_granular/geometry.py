"""Geometry of the Hele-Shaw cell and the mapping between camera images and grid.

Boundary convention
-------------------
The grid is cell-centred: ``nx = length / spacing`` cells along the flow direction x
and ``ny = width / spacing`` across it, with centres at ``x_i = (i + 1/2) Δx``
(``i = 0 … nx−1``), the paper's ``x_i = (i − 1/2) Δx`` with 1-based indices. The
Dirichlet values ``P = p_in`` (inlet) and ``P = 0`` (outlet) sit on the cell *faces*
at ``x = 0`` and ``x = length`` exactly, which is py-pde's ``{"value": ...}``
convention. The paper places its boundary nodes half a cell outside the medium, so
its Dirichlet values are ``(I + 1) Δx`` apart; here they are ``I Δx = length`` apart,
and the analytic solution, the Crank–Nicolson reference and the steady solve all use
that same ``length``. The long sides ``y = 0`` and ``y = width`` are sealed (zero
flux).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pde import CartesianGrid

from .validation import check_positive

__all__ = ["HeleShawCell"]


@dataclass(frozen=True)
class HeleShawCell:
    """Rectangular granular packing in a Hele-Shaw cell and its py-pde grid.

    Parameters
    ----------
    length : float
        Extent of the packing along the flow direction x [m] (paper: 0.70 m).
    width : float
        Extent across the flow y [m] (paper: 0.32 m).
    spacing : float or tuple of float
        Grid spacing [m]; a pair ``(dx, dy)`` gives non-square cells (paper: 2 mm).
    gap : float
        Plate separation h [m] (paper: 1 mm), used by the Bingham viscosity.
    pixel_size : float
        Camera scale [m/px] (paper: about 0.7 mm/px).

    Examples
    --------
    >>> cell = HeleShawCell()            # the paper's cell: 0.70 m × 0.32 m at 2 mm
    >>> cell.shape
    (350, 160)
    >>> cell.x[:3]                       # cell centres [m]; the inlet face is x = 0
    array([0.001, 0.003, 0.005])
    >>> cell.image_shape()               # (rows, cols) of a frame at 0.7 mm/px
    (457, 1000)
    >>> HeleShawCell(length=0.70, spacing=3e-3)
    Traceback (most recent call last):
    ...
    ValueError: `length` = 0.7 m is not a whole number of grid spacings (0.003 m); choose a spacing that divides it
    """

    length: float = 0.70
    width: float = 0.32
    spacing: float | tuple[float, float] = 2e-3
    gap: float = 1e-3
    pixel_size: float = 0.7e-3
    grid: CartesianGrid = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        check_positive("length", self.length)
        check_positive("width", self.width)
        check_positive("gap", self.gap)
        check_positive("pixel_size", self.pixel_size)
        dx, dy = self.spacings
        nx = self.length / dx
        ny = self.width / dy
        for name, n, extent, d in (("length", nx, self.length, dx), ("width", ny, self.width, dy)):
            if abs(n - round(n)) > 1e-6 * max(n, 1) or round(n) < 1:
                raise ValueError(
                    f"`{name}` = {extent} m is not a whole number of grid spacings "
                    f"({d} m); choose a spacing that divides it"
                )
        grid = CartesianGrid(
            [[0.0, self.length], [0.0, self.width]], [int(round(nx)), int(round(ny))]
        )
        object.__setattr__(self, "grid", grid)

    @property
    def spacings(self) -> tuple[float, float]:
        """Grid spacings ``(dx, dy)`` [m]."""
        if np.ndim(self.spacing) == 0:
            d = check_positive("spacing", self.spacing)
            return d, d
        dx, dy = self.spacing  # type: ignore[misc]
        return check_positive("spacing[0]", dx), check_positive("spacing[1]", dy)

    @property
    def shape(self) -> tuple[int, int]:
        """Number of cells ``(nx, ny)``."""
        return tuple(self.grid.shape)  # type: ignore[return-value]

    @property
    def area(self) -> float:
        """Area of the initial packing A0 [m²]."""
        return self.length * self.width

    @property
    def cell_area(self) -> float:
        """Area of one grid cell [m²]."""
        dx, dy = self.spacings
        return dx * dy

    @property
    def x(self) -> np.ndarray:
        """Cell-centre coordinates along the flow [m]."""
        return self.grid.axes_coords[0]

    @property
    def y(self) -> np.ndarray:
        """Cell-centre coordinates across the flow [m]."""
        return self.grid.axes_coords[1]

    def boundary_conditions(self, p_in: float, p_out: float = 0.0) -> dict:
        """py-pde boundary conditions: values on the x faces, no flux on the y faces."""
        return {
            "x-": {"value": float(p_in)},
            "x+": {"value": float(p_out)},
            "y-": {"derivative": 0.0},
            "y+": {"derivative": 0.0},
        }

    # image <-> grid -----------------------------------------------------------------
    def image_shape(self) -> tuple[int, int]:
        """Shape ``(rows, cols) = (y, x)`` of an image of the packing at ``pixel_size``."""
        return (
            int(round(self.width / self.pixel_size)),
            int(round(self.length / self.pixel_size)),
        )

    def check_image_shape(self, shape, what: str = "the image") -> None:
        """Refuse an image ``[row, col]`` that does not span the packing at ``pixel_size``.

        Images are always ``[row, col] = [y, x]``; the grid layout follows from the
        cell and the pixel size alone, never from the image's shape. A shape that
        differs from :meth:`image_shape` by more than one pixel of rounding in either
        direction (a transposed or rescaled image, a wrong pixel size) is an error
        that names both shapes and the pixel size the image would imply.
        """
        rows, cols = (int(n) for n in tuple(shape)[-2:])
        want_rows, want_cols = self.image_shape()
        if abs(rows - want_rows) <= 1 and abs(cols - want_cols) <= 1:
            return
        implied = (self.length / cols, self.width / rows)
        hint = (f"the image implies {implied[0]:.4g} m/px along x and {implied[1]:.4g} m/px "
                "along y")
        if (rows, cols) == (want_cols, want_rows):
            hint = "it looks transposed: images are [row, col] = [y, x]"
        raise ValueError(
            f"{what} is {rows} x {cols} px (rows x cols), but the {self.length} m x "
            f"{self.width} m cell at pixel_size {self.pixel_size} m/px spans {want_rows} x "
            f"{want_cols} px; {hint}. Fix [cell] pixel_size or the images."
        )

    def pixel_to_cell(self, col, row) -> tuple[np.ndarray, np.ndarray]:
        """Convert image pixel indices (col, row) to cell coordinates (x, y) [m].

        Pixel ``(0, 0)`` covers the corner ``x = 0`` (inlet), ``y = 0``; pixel centres
        lie at ``(index + 1/2) * pixel_size``.
        """
        x = (np.asarray(col, dtype=float) + 0.5) * self.pixel_size
        y = (np.asarray(row, dtype=float) + 0.5) * self.pixel_size
        return x, y

    def cell_to_pixel(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Convert cell coordinates (x, y) [m] to fractional pixel indices (col, row)."""
        col = np.asarray(x, dtype=float) / self.pixel_size - 0.5
        row = np.asarray(y, dtype=float) / self.pixel_size - 0.5
        return col, row

    def mask_from_image(self, image_mask, *, fraction: float = 0.5) -> np.ndarray:
        """Map a binary image of the packing (``[row, col] = [y, x]``) onto the grid.

        The image is assumed to span exactly the packing, ``width × length``; its own
        resolution may differ from ``pixel_size`` (the scale is taken from the image
        shape). A grid cell becomes channel when at least ``fraction`` of it is channel
        in the image. For an image at least as fine as the grid, "of it" means of the
        pixels whose centres lie in the cell (each pixel belongs to one cell, a
        majority vote); for a coarser image, of its area (area-weighted). Both agree
        when a cell holds a whole number of pixels; at a fractional number the
        centre rule inverts the way masks are drawn (:func:`channel_mask_image` of
        the virtual experiment: a pixel shows the cell its centre lies in), where
        area weights can flip a one-cell island of packing inside the channel.

        Parameters
        ----------
        image_mask : array_like of bool, shape (rows, cols)
            True where the image shows channel.
        fraction : float
            Minimal channel area fraction of a grid cell.

        Returns
        -------
        numpy.ndarray of bool, shape ``(nx, ny)``
            Mask in py-pde's ``[x, y]`` layout.
        """
        img = np.asarray(image_mask)
        if img.ndim != 2:
            raise ValueError(f"`image_mask` must be a 2-D image, got shape {img.shape}")
        if img.dtype != np.bool_:
            raise TypeError(
                f"`image_mask` must be boolean (True = channel), got dtype {img.dtype}"
            )
        nx, ny = self.shape
        rows, cols = img.shape
        if cols >= nx and rows >= ny:
            # every cell holds at least one pixel centre: vote over those pixels
            wx = _centre_matrix(cols, nx)
            wy = _centre_matrix(rows, ny)
        else:
            # fraction of every grid cell covered by each pixel, separable in x and y
            wx = _overlap_matrix(cols, nx)  # (nx, cols)
            wy = _overlap_matrix(rows, ny)  # (ny, rows)
        covered = wx @ img.astype(float).T @ wy.T  # (nx, ny)
        return covered >= fraction - 1e-12


def _centre_matrix(n_src: int, n_dst: int) -> np.ndarray:
    """Weights ``W[i, k] = 1/n_i`` for the ``n_i`` source bins whose centres lie in
    destination bin ``i`` (both partitions uniform on the unit interval; needs
    ``n_src >= n_dst``, so that every destination bin holds a centre). Rows sum to one."""
    owner = np.minimum(((np.arange(n_src) + 0.5) * n_dst / n_src).astype(int), n_dst - 1)
    w = np.zeros((n_dst, n_src))
    w[owner, np.arange(n_src)] = 1.0
    return w / w.sum(axis=1, keepdims=True)


def _overlap_matrix(n_src: int, n_dst: int) -> np.ndarray:
    """Weights ``W[i, k]``: fraction of destination bin ``i`` covered by source bin ``k``.

    Both partitions divide the unit interval uniformly; rows sum to one.
    """
    src = np.linspace(0.0, 1.0, n_src + 1)
    dst = np.linspace(0.0, 1.0, n_dst + 1)
    lo = np.maximum(dst[:-1, None], src[None, :-1])
    hi = np.minimum(dst[1:, None], src[None, 1:])
    return np.clip(hi - lo, 0.0, None) * n_dst
