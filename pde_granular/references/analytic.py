"""Closed-form pore pressure of a rigid 1-D medium (paper eq:analytic)."""

from __future__ import annotations

import numpy as np
from scipy.special import erfc

from ..validation import check_positive

__all__ = ["analytic_pressure_1d"]

# Below this Fourier number D t / L² the image (erfc) form is used: it converges in a
# handful of terms there, while the sine series of eq:analytic would need thousands.
_IMAGE_FORM_LIMIT = 0.05


def analytic_pressure_1d(x, t, length: float, diffusivity: float, p_in: float):
    r"""Pressure in a rigid slab after the inlet pressure is switched on at t = 0.

    Solves ``∂P/∂t = D ∂²P/∂x²`` on ``0 < x < L`` with ``P(0, t) = p_in``,
    ``P(L, t) = 0`` and ``P(x, 0) = 0`` (paper eq:analytic)::

        P = p_in (1 − x/L) − Σ_{n≥1} 2 p_in/(π n) sin(nπx/L) exp(−n²π² D t / L²)

    For small Fourier numbers ``D t / L² < 0.05`` the equivalent method-of-images
    form ``p_in Σ_k [erfc((2kL + x)/(2√(Dt))) − erfc((2(k+1)L − x)/(2√(Dt)))]`` is
    evaluated instead; both are summed until the remaining terms are below 1e-16
    relative, so the result is accurate to round-off at every t.

    Parameters
    ----------
    x : array_like
        Depth into the medium [m], ``0 <= x <= length``.
    t : array_like
        Time since the pressure was switched on [s], ``t >= 0``; broadcasts with x.
    length : float
        Distance L between the inlet and outlet [m]; the same L as the grid's
        Dirichlet faces (see :mod:`pde_granular.geometry`).
    diffusivity : float
        D [m²/s].
    p_in : float
        Inlet overpressure [Pa].

    Returns
    -------
    numpy.ndarray
        P(x, t) [Pa], broadcast shape of x and t.

    Examples
    --------
    At the characteristic time ``τ = L²/(2D)`` of the paper's cell the middle is within
    1 % of its steady value ``p_in/2``; long after, the profile is linear:

    >>> x = np.array([0.0, 0.175, 0.35])                  # depths [m], L = 0.70 m
    >>> analytic_pressure_1d(x, 0.77, 0.70, 0.318, 1e5).round()
    array([100000.,  74675.,  49541.])
    >>> bool(np.allclose(analytic_pressure_1d(x, 100.0, 0.70, 0.318, 1e5), 1e5 * (1 - x / 0.70)))
    True
    """
    length = check_positive("length", length)
    diffusivity = check_positive("diffusivity", diffusivity)
    p_in = check_positive("p_in", p_in)
    x, t = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(t, dtype=float))
    if np.any(x < 0) or np.any(x > length * (1 + 1e-12)):
        raise ValueError(f"`x` must lie in [0, length={length}] m")
    if np.any(t < 0) or not np.all(np.isfinite(t)):
        raise ValueError("`t` must be finite and non-negative")

    fourier = diffusivity * t / length**2
    out = np.empty(x.shape)
    small = fourier < _IMAGE_FORM_LIMIT
    if np.any(small):
        out[small] = _image_form(x[small], fourier[small], length)
    if np.any(~small):
        out[~small] = _sine_series(x[~small], fourier[~small], length)
    # t = 0 exactly: step profile (the inlet face itself carries p_in)
    zero = t == 0
    out[zero] = np.where(x[zero] == 0, 1.0, 0.0)
    return p_in * out


def _image_form(x: np.ndarray, fourier: np.ndarray, length: float) -> np.ndarray:
    """Dimensionless P/p_in by images; valid for any t, fast for small Fourier number."""
    xi = x / length
    root = 2.0 * np.sqrt(np.maximum(fourier, 1e-300))
    total = np.zeros_like(xi)
    for k in range(64):
        term = erfc((2 * k + xi) / root) - erfc((2 * (k + 1) - xi) / root)
        total += term
        if np.all(np.abs(term) < 1e-17):
            break
    return total


def _sine_series(x: np.ndarray, fourier: np.ndarray, length: float) -> np.ndarray:
    """Dimensionless P/p_in by the sine series of eq:analytic."""
    xi = x / length
    # exp(-n² π² F) < 1e-17 for all n >= n_max at the smallest F
    n_max = int(np.ceil(np.sqrt(40.0 / (np.pi**2 * fourier.min())))) + 1
    n = np.arange(1, n_max + 1)
    shape = xi.shape
    xi_f, f_f = xi.ravel(), fourier.ravel()
    series = (
        2.0 / (np.pi * n)[None, :]
        * np.sin(np.pi * n[None, :] * xi_f[:, None])
        * np.exp(-((np.pi * n[None, :]) ** 2) * f_f[:, None])
    ).sum(axis=1)
    return (1.0 - xi_f - series).reshape(shape)
