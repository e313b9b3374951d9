"""Camera frames of the virtual experiment: white beads, black tracers, dark channel.

A frame is drawn from the model state, never by warping a previous image:

* the packing is white (grey level ``white``) with about 10 % black tracer beads, a
  speckle pattern of Gaussian spots rendered by
  :func:`~pde_granular.virtual.speckle.render_speckles` at their *displaced* centres,
  so a sub-pixel motion of the beads is represented exactly;
* the darkening by the tracers is capped at ``max_darkening`` (overlapping spots
  saturate like a fully black area), which keeps every packing pixel above 30 % of its
  first-frame value;
* channel pixels are set to ``channel_level``, far below 30 % of the first frame, so
  the paper's segmentation rule (a pixel is channel where it is below 30 % of its
  value in the first frame) recovers the true channel;
* optional Gaussian blur (optics), additive Gaussian noise (sensor) and quantisation
  to 8 bits (or more).

Pixel geometry: the image spans exactly the packing, ``width × length``; pixel
``[row, col]`` has its centre at ``x = (col + ½) s_x``, ``y = (row + ½) s_y`` with
``s_x = length / cols`` and ``s_y = width / rows`` [m/px] (as
:meth:`~pde_granular.geometry.HeleShawCell.mask_from_image` assumes). Speckle
coordinates are in px with centres at integer ``(col, row)``, as in ``speckle.py``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy import ndimage

from ..validation import check_positive
from ..geometry import HeleShawCell
from .speckle import SpecklePattern, render_speckles, speckle_pattern

__all__ = [
    "ImageGeometry",
    "tracer_pattern",
    "channel_mask_image",
    "render_frame",
    "write_tiff",
]


class ImageGeometry:
    """Mapping between the camera pixels and the cell, for an image spanning the packing.

    Parameters
    ----------
    cell : HeleShawCell
    image_shape : (rows, cols)
        Image size; ``None`` takes :meth:`HeleShawCell.image_shape` (its pixel size).
    """

    def __init__(self, cell: HeleShawCell, image_shape: tuple[int, int] | None = None):
        if not isinstance(cell, HeleShawCell):
            raise TypeError(f"`cell` must be a HeleShawCell, got {type(cell).__name__}")
        self.cell = cell
        shape = cell.image_shape() if image_shape is None else image_shape
        try:
            rows, cols = (int(s) for s in shape)
        except (TypeError, ValueError):
            raise ValueError(f"`image_shape` must be (rows, cols), got {shape!r}") from None
        if rows < 2 or cols < 2 or (rows, cols) != tuple(shape):
            raise ValueError(f"`image_shape` must be two integers >= 2, got {shape!r}")
        self.shape = (rows, cols)
        self.pixel_size_x = cell.length / cols
        self.pixel_size_y = cell.width / rows

    @property
    def x(self) -> np.ndarray:
        """Pixel-centre x of every column [m]."""
        return (np.arange(self.shape[1]) + 0.5) * self.pixel_size_x

    @property
    def y(self) -> np.ndarray:
        """Pixel-centre y of every row [m]."""
        return (np.arange(self.shape[0]) + 0.5) * self.pixel_size_y

    def to_metres(self, col, row) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (centres at integers) to cell coordinates [m]."""
        return ((np.asarray(col, dtype=float) + 0.5) * self.pixel_size_x,
                (np.asarray(row, dtype=float) + 0.5) * self.pixel_size_y)

    def pixel_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """``(x, y)`` [m] of all pixel centres, arrays of the image shape."""
        return np.meshgrid(self.x, self.y, indexing="xy")

    def cell_index(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Grid indices ``(i, j)`` of the cells containing the points ``(x, y)`` [m]."""
        dx, dy = self.cell.spacings
        nx, ny = self.cell.shape
        i = np.clip(np.floor(np.asarray(x) / dx).astype(int), 0, nx - 1)
        j = np.clip(np.floor(np.asarray(y) / dy).astype(int), 0, ny - 1)
        return i, j


def tracer_pattern(
    geometry: ImageGeometry,
    rng: np.random.Generator,
    *,
    tracer_fraction: float = 0.1,
    sigma: tuple[float, float] = (1.0, 1.6),
    amplitude: tuple[float, float] = (0.5, 0.9),
) -> SpecklePattern:
    """Black tracer beads as speckles covering about ``tracer_fraction`` of the image.

    The number density is ``tracer_fraction / (π σ̄²)`` per px², i.e. the spots' area
    within one radius covers that fraction. Centres lie inside the image, so every
    tracer is a bead of the packing.

    Parameters
    ----------
    geometry : ImageGeometry
    rng : numpy.random.Generator
    tracer_fraction : float
        Area fraction of black tracers (paper: about 10 % of the beads are dyed).
    sigma, amplitude : (low, high)
        Spot radius [px] and darkness range, see :func:`speckle_pattern`.
    """
    frac = check_positive("tracer_fraction", tracer_fraction)
    if frac >= 1:
        raise ValueError(f"`tracer_fraction` must be below 1, got {frac}")
    s_mean = 0.5 * (float(sigma[0]) + float(sigma[1]))
    pattern = speckle_pattern(
        geometry.shape, density=frac / (np.pi * s_mean**2), sigma=sigma,
        amplitude=amplitude, margin=0.0, seed=rng,
    )
    rows, cols = geometry.shape
    # keep the centres on the packing (pixel centres span −½ … n − ½)
    x = np.clip(pattern.x - 0.5, -0.5, cols - 0.5)
    y = np.clip(pattern.y - 0.5, -0.5, rows - 0.5)
    return SpecklePattern(x, y, pattern.sigma, pattern.amplitude)


def channel_mask_image(channel_mask, geometry: ImageGeometry) -> np.ndarray:
    """Channel mask in pixels: a pixel is channel when its centre lies in a channel cell.

    Parameters
    ----------
    channel_mask : array_like of bool, shape (nx, ny)
        Grid mask ``[x, y]``.
    geometry : ImageGeometry

    Returns
    -------
    numpy.ndarray of bool, shape (rows, cols)
    """
    mask = np.asarray(channel_mask)
    if mask.dtype != np.bool_ or mask.shape != geometry.cell.shape:
        raise ValueError(
            f"`channel_mask` must be a boolean grid mask of shape {geometry.cell.shape}, "
            f"got {mask.dtype} {mask.shape}"
        )
    i, _ = geometry.cell_index(geometry.x, np.zeros(1))
    _, j = geometry.cell_index(np.zeros(1), geometry.y)
    return mask[np.ix_(i, j)].T


def render_frame(
    pattern: SpecklePattern,
    geometry: ImageGeometry,
    displacement=None,
    channel_image=None,
    *,
    white: float = 0.85,
    max_darkening: float = 0.6,
    channel_level: float = 0.04,
    blur: float = 0.0,
    noise: float = 0.0,
    bit_depth: int | None = 8,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """One camera frame of the packing.

    Parameters
    ----------
    pattern : SpecklePattern
        Tracer beads at their reference positions [px].
    geometry : ImageGeometry
    displacement : None, (u, v) or ndarray (N, 2)
        Total displacement of each tracer from its reference position [px].
    channel_image : array_like of bool, shape (rows, cols), optional
        True where the channel (empty of beads) is.
    white : float
        Grey level of the white beads (fraction of full scale).
    max_darkening : float
        Largest relative darkening by tracers, ``I ≥ white · (1 − max_darkening)``;
        must stay below 0.7 for the 30 % segmentation rule.
    channel_level : float
        Grey level of the channel (fraction of full scale).
    blur : float
        Standard deviation of a Gaussian blur [px] (0: none).
    noise : float
        Standard deviation of additive Gaussian noise (fraction of full scale). With
        the default levels, noise up to about 0.02 keeps the 30 % rule exact: the
        darkest packing pixel (0.34) stays well above 30 % of the brightest first
        frame value (0.26) and the channel (0.04) well below 30 % of the darkest.
    bit_depth : int or None
        Quantise to ``uint8`` (8) or ``uint16`` (10–16 bits); None keeps float64.
    rng : numpy.random.Generator, optional
        Noise source (required when ``noise > 0``).

    Returns
    -------
    numpy.ndarray, shape ``geometry.shape``
    """
    white = check_positive("white", white)
    max_darkening = check_positive("max_darkening", max_darkening)
    if max_darkening >= 0.7:
        raise ValueError(
            f"`max_darkening` must be below 0.7 so that tracers stay above 30 % of the "
            f"first frame, got {max_darkening}"
        )
    channel_level = check_positive("channel_level", channel_level, allow_zero=True)
    if channel_level >= 0.3 * white * (1 - max_darkening):
        raise ValueError(
            f"`channel_level` ({channel_level}) must be below 30 % of the darkest packing "
            f"grey level ({white * (1 - max_darkening)}) for the segmentation rule"
        )
    blur = check_positive("blur", blur, allow_zero=True)
    noise = check_positive("noise", noise, allow_zero=True)
    spots = render_speckles(pattern, geometry.shape, displacement, background=0.0)
    image = white * (1.0 - np.minimum(spots, max_darkening))
    if channel_image is not None:
        ch = np.asarray(channel_image)
        if ch.dtype != np.bool_ or ch.shape != geometry.shape:
            raise ValueError(
                f"`channel_image` must be a boolean image of shape {geometry.shape}, got "
                f"{ch.dtype} {ch.shape}"
            )
        image[ch] = channel_level
    if blur > 0:
        image = ndimage.gaussian_filter(image, blur, mode="nearest")
    if noise > 0:
        if not isinstance(rng, np.random.Generator):
            raise TypeError("`rng` must be a numpy.random.Generator when `noise` > 0")
        image = image + rng.normal(0.0, noise, image.shape)
    if bit_depth is None:
        return image
    if bit_depth not in (8, 10, 12, 14, 16):
        raise ValueError(f"`bit_depth` must be 8, 10, 12, 14, 16 or None, got {bit_depth!r}")
    full = 2**bit_depth - 1
    counts = np.rint(np.clip(image, 0.0, 1.0) * full)
    return counts.astype(np.uint8 if bit_depth == 8 else np.uint16)


def write_tiff(path, image: np.ndarray) -> Path:
    """Write one frame as a lossless greyscale TIFF (deflate with the horizontal
    predictor); returns the path.

    Any TIFF reader opens it. Speckle with sensor noise compresses to about 0.81 of
    its bytes (the default film: 10 ms to write and 3–4 ms to read a 700 × 320 frame,
    against 0.5–1 ms uncompressed): a fifth less film for a read that is under 1 % of
    a frame's DIC.
    """
    import tifffile

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tifffile.imwrite(path, np.asarray(image), photometric="minisblack",
                     compression="zlib", predictor=True)
    return path
