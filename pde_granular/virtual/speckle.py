"""Synthetic speckle images with exactly known motion, the ground truth for DIC.

Each speckle is a Gaussian spot of intensity ``A exp(−r² / 2σ²)``. A pixel records the
integral of the intensity over its area (a unit square around its centre, centres at
integer coordinates ``x = col``, ``y = row``), which separates into erf differences:

    I[row, col] = background + Σ_s A_s (π σ_s² / 2) · Ex_s(col) · Ey_s(row),
    Ex_s(col) = erf((col + ½ − x_s)/(√2 σ_s)) − erf((col − ½ − x_s)/(√2 σ_s)).

No image is ever interpolated, so a sub-pixel shift of the speckles is represented
exactly (up to the truncation of each spot at 5 σ, below 4e-6 of its peak). A
deformed image draws the same speckles at displaced centres ``x_s + u(x_s, y_s)``;
the spots keep their round shape, which for the small strains of a DIC test changes
nothing measurable at the subset centres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numba as nb
import numpy as np

__all__ = ["SpecklePattern", "speckle_pattern", "render_speckles"]

_TRUNCATION = 5.0


@dataclass(frozen=True)
class SpecklePattern:
    """Speckle centres ``x, y`` [px], radii ``sigma`` [px] and peak intensities."""

    x: np.ndarray
    y: np.ndarray
    sigma: np.ndarray
    amplitude: np.ndarray

    def __len__(self) -> int:
        return int(self.x.size)


def speckle_pattern(
    shape: tuple[int, int],
    *,
    density: float = 0.04,
    sigma: float | tuple[float, float] = (1.2, 2.0),
    amplitude: float | tuple[float, float] = (0.4, 0.8),
    margin: float = 10.0,
    seed: int | np.random.Generator | None = None,
) -> SpecklePattern:
    """Random speckles covering an image of ``shape = (rows, cols)``.

    Parameters
    ----------
    shape : (int, int)
        Image size; speckles are scattered over it plus ``margin`` px on each side so
        that material entering the field of view is textured too.
    density : float
        Speckles per px².
    sigma, amplitude : float or (low, high)
        Spot radius [px] and peak intensity (fraction of full scale); a pair draws
        uniformly from the range.
    seed : int or Generator, optional
    """
    rows, cols = (int(s) for s in shape)
    if rows < 1 or cols < 1:
        raise ValueError(f"`shape` must be two positive sizes, got {shape!r}")
    if not density > 0:
        raise ValueError(f"`density` must be positive [1/px²], got {density!r}")
    rng = np.random.default_rng(seed)
    area = (rows + 2 * margin) * (cols + 2 * margin)
    n = int(rng.poisson(density * area))

    def draw(value, name):
        if np.ndim(value) == 0:
            if not float(value) > 0:
                raise ValueError(f"`{name}` must be positive, got {value!r}")
            return np.full(n, float(value))
        lo, hi = (float(v) for v in value)
        if not 0 < lo <= hi:
            raise ValueError(f"`{name}` range must satisfy 0 < low <= high, got {value!r}")
        return rng.uniform(lo, hi, n)

    x = rng.uniform(-margin, cols + margin, n)
    y = rng.uniform(-margin, rows + margin, n)
    return SpecklePattern(x, y, draw(sigma, "sigma"), draw(amplitude, "amplitude"))


@nb.njit(cache=True)
def _render(image, xs, ys, sigmas_x, sigmas_y, amps):
    rows, cols = image.shape
    ex = np.empty(cols + 1)
    ey = np.empty(rows + 1)
    for s in range(xs.size):
        xc = xs[s]
        yc = ys[s]
        sgx = sigmas_x[s]
        sgy = sigmas_y[s]
        c0 = max(int(math.floor(xc - _TRUNCATION * sgx)), 0)
        c1 = min(int(math.ceil(xc + _TRUNCATION * sgx)), cols - 1)
        r0 = max(int(math.floor(yc - _TRUNCATION * sgy)), 0)
        r1 = min(int(math.ceil(yc + _TRUNCATION * sgy)), rows - 1)
        if c0 > c1 or r0 > r1:
            continue
        inv_x = 1.0 / (math.sqrt(2.0) * sgx)
        inv_y = 1.0 / (math.sqrt(2.0) * sgy)
        # erf at the pixel edges, then differences give the per-pixel integrals
        prev = math.erf((c0 - 0.5 - xc) * inv_x)
        for c in range(c0, c1 + 1):
            nxt = math.erf((c + 0.5 - xc) * inv_x)
            ex[c - c0] = nxt - prev
            prev = nxt
        prev = math.erf((r0 - 0.5 - yc) * inv_y)
        for r in range(r0, r1 + 1):
            nxt = math.erf((r + 0.5 - yc) * inv_y)
            ey[r - r0] = nxt - prev
            prev = nxt
        scale = amps[s] * 0.5 * math.pi * sgx * sgy
        for r in range(r0, r1 + 1):
            wy = scale * ey[r - r0]
            for c in range(c0, c1 + 1):
                image[r, c] += wy * ex[c - c0]


def render_speckles(
    pattern: SpecklePattern,
    shape: tuple[int, int],
    displacement: tuple[float, float] | Callable | np.ndarray | None = None,
    *,
    background: float = 0.1,
    noise: float = 0.0,
    bit_depth: int | None = None,
    seed: int | np.random.Generator | None = None,
    deform_spots: bool = False,
) -> np.ndarray:
    """Render ``pattern`` with its speckles moved by ``displacement``.

    Parameters
    ----------
    pattern : SpecklePattern
    shape : (rows, cols)
    displacement : None, (u, v), callable or ndarray (N, 2)
        Motion of the speckles [px]: a constant ``(u, v)``; a function
        ``(x, y) -> (u, v)`` of the reference positions (Lagrangian); or one ``(u, v)``
        row per speckle.
    background : float
        Uniform grey level (fraction of full scale).
    noise : float
        Standard deviation of additive Gaussian noise (fraction of full scale).
    bit_depth : int, optional
        Quantise to this many bits: values are clipped to [0, 1] (saturation) and the
        result is ``uint8``/``uint16`` counts. Otherwise float64 in full-scale units.
    seed : int or Generator, optional
        Noise generator.
    deform_spots : bool
        With a displacement *function*, also stretch each spot by the local normal
        strains, ``σ_x (1 + ∂u/∂x)`` and ``σ_y (1 + ∂v/∂y)`` (central differences at
        the spot centre; shear is not represented, the spots stay axis-aligned).
        Without it the spots move but keep their shape, which biases strain-sensitive
        measurements (e.g. higher-order shape functions) by a few per cent.

    Returns
    -------
    ndarray, shape ``shape``
    """
    rows, cols = (int(s) for s in shape)
    xs = np.asarray(pattern.x, dtype=float)
    ys = np.asarray(pattern.y, dtype=float)
    sig_x = np.asarray(pattern.sigma, dtype=float)
    sig_y = sig_x
    if deform_spots and not callable(displacement):
        raise ValueError("`deform_spots` needs `displacement` to be a function of (x, y)")
    if displacement is not None:
        if callable(displacement):
            u, v = displacement(xs, ys)
            if deform_spots:
                h = 1e-3
                dudx = (np.asarray(displacement(xs + h, ys)[0]) - np.asarray(displacement(xs - h, ys)[0])) / (2 * h)
                dvdy = (np.asarray(displacement(xs, ys + h)[1]) - np.asarray(displacement(xs, ys - h)[1])) / (2 * h)
                sig_x = sig_x * (1.0 + dudx)
                sig_y = sig_y * (1.0 + dvdy)
                if np.any(sig_x <= 0) or np.any(sig_y <= 0):
                    raise ValueError("`displacement` compresses a spot to zero size (∂u/∂x <= -1)")
        else:
            d = np.asarray(displacement, dtype=float)
            if d.shape == (2,):
                u, v = d
            elif d.shape == (xs.size, 2):
                u, v = d[:, 0], d[:, 1]
            else:
                raise ValueError(
                    "`displacement` must be (u, v), a function or an array of shape "
                    f"({xs.size}, 2), got shape {d.shape}"
                )
        xs = xs + np.broadcast_to(np.asarray(u, dtype=float), xs.shape)
        ys = ys + np.broadcast_to(np.asarray(v, dtype=float), ys.shape)
    if not (np.all(np.isfinite(xs)) and np.all(np.isfinite(ys))):
        raise ValueError("`displacement` produced NaN or infinite speckle positions")
    image = np.full((rows, cols), float(background))
    _render(
        image, np.ascontiguousarray(xs), np.ascontiguousarray(ys),
        np.ascontiguousarray(np.broadcast_to(sig_x, xs.shape), dtype=float),
        np.ascontiguousarray(np.broadcast_to(sig_y, xs.shape), dtype=float),
        np.ascontiguousarray(pattern.amplitude, dtype=float),
    )
    if noise:
        if noise < 0:
            raise ValueError(f"`noise` must be non-negative, got {noise}")
        image += np.random.default_rng(seed).normal(0.0, noise, image.shape)
    if bit_depth is None:
        return image
    if bit_depth not in (8, 10, 12, 14, 16):
        raise ValueError(f"`bit_depth` must be 8, 10, 12, 14 or 16, got {bit_depth!r}")
    full = 2**bit_depth - 1
    counts = np.rint(np.clip(image, 0.0, 1.0) * full)
    return counts.astype(np.uint8 if bit_depth == 8 else np.uint16)
