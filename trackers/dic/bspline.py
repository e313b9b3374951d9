"""Cubic and quintic B-spline interpolation of images for sub-pixel correlation.

An image ``I[row, col]`` is represented as ``s(x, y) = Σ c[k, l] β(x − l) β(y − k)``
with the centred B-spline ``β`` of order 3 or 5. The coefficients ``c`` are found once
per image by the recursive prefilter of :func:`scipy.ndimage.spline_filter` (mirror
boundaries), so that ``s`` reproduces the pixel values exactly at pixel centres; the
evaluation at arbitrary points, which dominates the cost of the correlation, runs in
numba. Coordinates are in pixels with ``x`` = column and ``y`` = row, pixel centres at
integers.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
from scipy import ndimage

__all__ = [
    "SplineImage",
    "DEFAULT_INTERPOLATION",
    "QUINTIC_BELOW_RADIUS",
    "speckle_radius",
    "choose_interpolation",
    "spline_coefficients",
    "spline_gradient_at_pixels",
    "evaluate",
]

#: padding of the coefficient array on every side [px]; the quintic kernel reaches
#: three coefficients beyond the integer part, and one more keeps the bounds test cheap
PAD = 4
#: margin beyond PAD that the prefilter sees and that is then discarded [px]
_EXTRA = 24

_ORDERS = {"bicubic": 3, "cubic": 3, "quintic": 5}

#: interpolation of :func:`~trackers.dic.correlate` unless given ("auto" chooses per image)
DEFAULT_INTERPOLATION = "bicubic"
#: "auto" takes quintic splines for speckles of a measured radius below this [px]
#: (``benchmarks/dic_interpolation.py``, shift (0.35, −0.25) px, radius-20 subsets:
#: noise-free, bicubic errs by 4.3e-3 px RMS at σ = 1 px and 0.9e-3 at 1.5 px, quintic
#: by 1.0e-3 and 0.1e-3; from 1.5 px on bicubic's error is below a fifth of the
#: 0.005 px noise of an 8-bit image with 1 % noise, and quintic costs 2–5 times the
#: time per subset)
QUINTIC_BELOW_RADIUS = 1.5


def speckle_radius(image: np.ndarray) -> float:
    """Radius σ [px] of Gaussian speckles that give the image's autocorrelation at 1 px.

    A random field of Gaussian spots ``exp(−r²/2σ²)`` has the autocorrelation
    ``exp(−r²/4σ²)``, so its value at a lag of one pixel, ``ρ₁ = 1 − g/(2V)`` with
    ``g`` the mean squared difference of neighbouring pixels (rows and columns
    averaged) and ``V`` the variance, gives ``σ = 1/(2√(−ln ρ₁))``. On rendered
    speckles of σ = 1–4 px it returns σ to within 4 % (the pixel's area adds about
    1/12 px² to σ²); noise lowers it (8-bit with 1 % noise: −1 % at 1 px, −8 % at
    4 px), which errs towards the more accurate quintic splines.

    Returns
    -------
    float
        σ [px]; 0 for a field with no correlation between neighbours (noise), inf
        for a constant image.
    """
    arr = np.asarray(image, dtype=np.float64)
    if arr.ndim != 2 or min(arr.shape) < 2:
        raise ValueError(f"`image` must be 2-D with at least 2 × 2 pixels, got shape {arr.shape}")
    arr = arr - arr.mean()
    variance = float(np.mean(arr * arr))
    if variance == 0.0:
        return math.inf
    g = 0.5 * (float(np.mean(np.diff(arr, axis=0) ** 2)) + float(np.mean(np.diff(arr, axis=1) ** 2)))
    rho1 = 1.0 - g / (2.0 * variance)
    if rho1 <= 0.0:
        return 0.0
    if rho1 >= 1.0:
        return math.inf
    return 0.5 / math.sqrt(-math.log(rho1))


def choose_interpolation(image: np.ndarray) -> str:
    """``"quintic"`` for speckles finer than :data:`QUINTIC_BELOW_RADIUS`, else ``"bicubic"``."""
    return "quintic" if speckle_radius(image) < QUINTIC_BELOW_RADIUS else "bicubic"


def interpolation_order(interpolation: str | int, image: np.ndarray | None = None) -> int:
    """Translate ``"bicubic"``/``"quintic"`` (or 3/5) to the spline order.

    ``"auto"`` needs the ``image`` it is for (:func:`choose_interpolation`).
    """
    if isinstance(interpolation, (int, np.integer)) and int(interpolation) in (3, 5):
        return int(interpolation)
    name = str(interpolation).lower()
    if name == "auto":
        if image is None:
            raise ValueError("`interpolation='auto'` chooses from an image; none was given")
        name = choose_interpolation(image)
    try:
        return _ORDERS[name]
    except KeyError:
        raise ValueError(
            f"`interpolation` must be 'auto', 'bicubic' or 'quintic', got {interpolation!r}"
        ) from None


def _beta(order: int, x: float) -> float:
    """Centred B-spline of order 3 or 5 at ``x`` (plain Python, used for tables)."""
    a = abs(x)
    if order == 3:
        if a < 1:
            return 2.0 / 3.0 - a * a + 0.5 * a**3
        if a < 2:
            return (2 - a) ** 3 / 6.0
        return 0.0
    if a < 1:
        return ((3 - a) ** 5 - 6 * (2 - a) ** 5 + 15 * (1 - a) ** 5) / 120.0
    if a < 2:
        return ((3 - a) ** 5 - 6 * (2 - a) ** 5) / 120.0
    if a < 3:
        return (3 - a) ** 5 / 120.0
    return 0.0


def _dbeta(order: int, x: float) -> float:
    """Derivative of :func:`_beta` with respect to ``x``."""
    a = abs(x)
    sign = 1.0 if x >= 0 else -1.0
    if order == 3:
        if a < 1:
            d = -2 * a + 1.5 * a * a
        elif a < 2:
            d = -0.5 * (2 - a) ** 2
        else:
            d = 0.0
    else:
        if a < 1:
            d = (-5 * (3 - a) ** 4 + 30 * (2 - a) ** 4 - 75 * (1 - a) ** 4) / 120.0
        elif a < 2:
            d = (-5 * (3 - a) ** 4 + 30 * (2 - a) ** 4) / 120.0
        elif a < 3:
            d = -5 * (3 - a) ** 4 / 120.0
        else:
            d = 0.0
    return sign * d


def spline_coefficients(image: np.ndarray, order: int = 3) -> np.ndarray:
    """B-spline coefficients of ``image``, padded by :data:`PAD` pixels on each side.

    The padding continues the mirror-symmetric extension that the prefilter assumes,
    so that the spline near the border is the same as that of the unpadded image.

    Parameters
    ----------
    image : ndarray, shape (rows, cols)
        Grey values (any units).
    order : {3, 5}
        Spline order.

    Returns
    -------
    ndarray, shape (rows + 2 PAD, cols + 2 PAD), float64, C-contiguous
    """
    img = np.asarray(image, dtype=np.float64)
    # half-sample symmetric padding (numpy "symmetric" = scipy "reflect") with the
    # matching prefilter boundary: the padded spline is the one of the reflected
    # infinite image; the extra margin (cut again) keeps the truncation of the
    # recursive filter at the padded edge (pole 0.43 for order 5) below 1e-9
    padded = np.pad(img, PAD + _EXTRA, mode="symmetric")
    coef = ndimage.spline_filter(padded, order=order, mode="reflect", output=np.float64)
    return np.ascontiguousarray(coef[_EXTRA:-_EXTRA, _EXTRA:-_EXTRA])


def spline_gradient_at_pixels(coef: np.ndarray, order: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Exact spline derivatives ``(∂s/∂x, ∂s/∂y)`` at the pixel centres [grey/px].

    At integer positions the spline is a short separable convolution of the
    coefficients with ``β(m)`` and ``β'(m)``, so the reference-image gradient used by
    the Gauss–Newton Hessian is consistent with the interpolant of the deformed image.

    Parameters
    ----------
    coef : ndarray
        Padded coefficients from :func:`spline_coefficients`.
    order : {3, 5}

    Returns
    -------
    gx, gy : ndarray, shape of the unpadded image
    """
    half = (order + 1) // 2
    m = np.arange(-half, half + 1)
    b = np.array([_beta(order, k) for k in m])
    db = np.array([_dbeta(order, k) for k in m])
    # convolve1d computes Σ_m w[m] c[i − m], i.e. s(i) = Σ_k c[k] β(i − k)
    gx = ndimage.convolve1d(ndimage.convolve1d(coef, b, axis=0), db, axis=1)
    gy = ndimage.convolve1d(ndimage.convolve1d(coef, db, axis=0), b, axis=1)
    inner = (slice(PAD, -PAD), slice(PAD, -PAD))
    return np.ascontiguousarray(gx[inner]), np.ascontiguousarray(gy[inner])


@nb.njit(inline="always", fastmath=True)
def cubic_weights(t):
    """Weights of the four coefficients ``i−1 … i+2`` at fraction ``t`` ∈ [0, 1)."""
    s = 1.0 - t
    t2 = t * t
    w0 = s * s * s * (1.0 / 6.0)
    w3 = t2 * t * (1.0 / 6.0)
    w1 = 2.0 / 3.0 - t2 + 0.5 * t2 * t
    w2 = 1.0 - w0 - w1 - w3
    return w0, w1, w2, w3


@nb.njit(inline="always", fastmath=True)
def eval_cubic(coef, x, y):
    """Cubic spline value at ``(x, y)`` [px]; the caller guarantees the bounds."""
    fx = math.floor(x)
    fy = math.floor(y)
    ix = int(fx) + PAD - 1
    iy = int(fy) + PAD - 1
    a0, a1, a2, a3 = cubic_weights(x - fx)
    b0, b1, b2, b3 = cubic_weights(y - fy)
    r0 = coef[iy, ix] * a0 + coef[iy, ix + 1] * a1 + coef[iy, ix + 2] * a2 + coef[iy, ix + 3] * a3
    r1 = (
        coef[iy + 1, ix] * a0
        + coef[iy + 1, ix + 1] * a1
        + coef[iy + 1, ix + 2] * a2
        + coef[iy + 1, ix + 3] * a3
    )
    r2 = (
        coef[iy + 2, ix] * a0
        + coef[iy + 2, ix + 1] * a1
        + coef[iy + 2, ix + 2] * a2
        + coef[iy + 2, ix + 3] * a3
    )
    r3 = (
        coef[iy + 3, ix] * a0
        + coef[iy + 3, ix + 1] * a1
        + coef[iy + 3, ix + 2] * a2
        + coef[iy + 3, ix + 3] * a3
    )
    return r0 * b0 + r1 * b1 + r2 * b2 + r3 * b3


@nb.njit(inline="always", fastmath=True)
def _quintic_weight(a):
    """Centred quintic B-spline at distance ``a`` ≥ 0."""
    if a < 1.0:
        p = 3.0 - a
        q = 2.0 - a
        r = 1.0 - a
        return (p**5 - 6.0 * q**5 + 15.0 * r**5) * (1.0 / 120.0)
    if a < 2.0:
        p = 3.0 - a
        q = 2.0 - a
        return (p**5 - 6.0 * q**5) * (1.0 / 120.0)
    if a < 3.0:
        p = 3.0 - a
        return p**5 * (1.0 / 120.0)
    return 0.0


@nb.njit(inline="always", fastmath=True)
def eval_quintic(coef, x, y):
    """Quintic spline value at ``(x, y)`` [px] (coefficients ``i−2 … i+3``)."""
    fx = math.floor(x)
    fy = math.floor(y)
    tx = x - fx
    ty = y - fy
    ix = int(fx) + PAD - 2
    iy = int(fy) + PAD - 2
    total = 0.0
    for k in range(6):
        wy = _quintic_weight(abs(ty - (k - 2)))
        row = 0.0
        for m in range(6):
            row += coef[iy + k, ix + m] * _quintic_weight(abs(tx - (m - 2)))
        total += wy * row
    return total


@nb.njit(cache=True)
def _evaluate_many(coef, xs, ys, order, out):
    rows = coef.shape[0] - 2 * PAD
    cols = coef.shape[1] - 2 * PAD
    for i in range(xs.size):
        x = xs[i]
        y = ys[i]
        if not (0.0 <= x <= cols - 1 and 0.0 <= y <= rows - 1):
            out[i] = np.nan
        elif order == 3:
            out[i] = eval_cubic(coef, x, y)
        else:
            out[i] = eval_quintic(coef, x, y)


def evaluate(coef: np.ndarray, x, y, order: int = 3) -> np.ndarray:
    """Evaluate the spline at points ``(x, y)`` [px]; NaN outside the image.

    Parameters
    ----------
    coef : ndarray
        Padded coefficients from :func:`spline_coefficients`.
    x, y : array_like
        Column and row coordinates (broadcast together).
    order : {3, 5}
    """
    xs, ys = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
    out = np.empty(xs.size)
    _evaluate_many(coef, np.ascontiguousarray(xs).ravel(), np.ascontiguousarray(ys).ravel(), order, out)
    return out.reshape(xs.shape)


class SplineImage:
    """An image with its B-spline coefficients and exact pixel-centre gradients.

    Parameters
    ----------
    image : ndarray, shape (rows, cols)
        Grey values, finite.
    interpolation : {"auto", "bicubic", "quintic"} or {3, 5}
        "auto": quintic for speckles finer than :data:`QUINTIC_BELOW_RADIUS`
        (measured on this image by :func:`speckle_radius`), else bicubic.
    """

    def __init__(self, image: np.ndarray, interpolation: str | int = DEFAULT_INTERPOLATION):
        self.image = np.ascontiguousarray(image, dtype=np.float64)
        self.order = interpolation_order(interpolation, self.image)
        self.coef = spline_coefficients(self.image, self.order)
        self._gradient: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def shape(self) -> tuple[int, int]:
        return self.image.shape  # type: ignore[return-value]

    @property
    def gradient(self) -> tuple[np.ndarray, np.ndarray]:
        """``(∂I/∂x, ∂I/∂y)`` at the pixel centres [grey/px], computed on first use."""
        if self._gradient is None:
            self._gradient = spline_gradient_at_pixels(self.coef, self.order)
        return self._gradient

    def __call__(self, x, y) -> np.ndarray:
        return evaluate(self.coef, x, y, self.order)
