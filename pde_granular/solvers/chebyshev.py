"""Chebyshev expansion of the matrix exponential on a real negative spectrum.

For a linear operator ``A`` whose spectrum lies in ``[−ρ, 0]`` the propagator over a
step ``τ`` is expanded as (Tal-Ezer & Kosloff's method)::

    exp(τA) = Σ'_k c_k T_k(X),   X = I + (2/ρ) A,   c_k = 2 e^{−λ/2} I_k(λ/2),

with ``λ = ρτ``, ``T_k`` the Chebyshev polynomials (spectrum of X in ``[−1, 1]``) and
``I_k`` the modified Bessel functions; the prime halves the ``k = 0`` term. The
coefficients are positive and sum to one, and they fall off like
``exp(−k²/λ)`` once ``k > √λ``, so a degree ``m ≈ √(λ ln(1/ε))`` reaches an accuracy
ε. This module holds the pure functions: coefficients and the degree for a tolerance.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import ive

__all__ = [
    "chebyshev_coefficients",
    "truncation_tails",
    "accumulation_bounds",
    "degree_for_tolerance",
]

# coefficients below this are dropped: far beneath any tolerance and round-off
_NEGLIGIBLE = 1e-20


def chebyshev_coefficients(lam: float) -> np.ndarray:
    """Coefficients ``c_k`` of ``exp(−λ(1 − x)/2)`` in Chebyshev polynomials of x.

    Parameters
    ----------
    lam : float
        ``λ = ρ τ ≥ 0``, the step times the spectral bound (dimensionless).

    Returns
    -------
    numpy.ndarray
        ``c_0 … c_K`` with the ``k = 0`` term already halved, so that
        ``Σ_k c_k T_k(x) = exp(λ(x − 1)/2)``; ``K`` is where the terms fall below 1e-20.
    """
    if not (lam >= 0 and math.isfinite(lam)):
        raise ValueError(f"`lam` must be finite and non-negative, got {lam}")
    z = 0.5 * lam
    # Gaussian fall-off exp(−k²/(2z)) beyond √z: 46 e-folds reach 1e-20
    k_max = int(math.ceil(math.sqrt(2.0 * 46.0 * max(z, 1.0)))) + 32
    while True:
        coeffs = 2.0 * ive(np.arange(k_max + 1), z)  # ive = e^{-z} I_k(z), no overflow
        if coeffs[-1] < _NEGLIGIBLE or k_max > 10**7:
            break
        k_max *= 2
    coeffs[0] *= 0.5
    keep = np.nonzero(coeffs >= _NEGLIGIBLE)[0]
    last = int(keep[-1]) if keep.size else 0
    return coeffs[: last + 1]


def truncation_tails(coeffs: np.ndarray) -> np.ndarray:
    """``tail[m] = Σ_{k>m} c_k``, the weight left out by stopping at degree m.

    Summed from the far end so that small tails keep their relative accuracy.
    """
    rev = np.cumsum(coeffs[::-1])[::-1]  # rev[m] = Σ_{k≥m}
    return np.append(rev[1:], 0.0)


def accumulation_bounds(coeffs: np.ndarray, lam: float) -> np.ndarray:
    """Bound ``A[m]`` of the error accumulated over any number of repeated intervals.

    Stopping at degree m (with the left-out weight put on the initial state, so
    that the steady mode is exact) changes the factor applied to an eigenmode with
    ``x = 1 − 2u/λ`` (u = decay rate × interval) by
    ``e(x) = Σ_{k>m} c_k (T_k(x) − 1)``, and ``|T_k(x) − 1| ≤ min(2, k²(1 − x))``.
    Repeating the interval damps an error made in that mode by ``e^{−u}`` per
    interval, so the sum over all intervals is at most ``|e| / (1 − e^{−u})``.
    Splitting at u = 1 gives, for every mode,

        A[m] = 2 / (1 − 1/e) · Σ_{k>m} c_k max(1, k²/λ),

    times the amplitude of the mode. Slow modes (small u) matter: their per-step
    error is small but does not decay, which is why a plain per-step tolerance lets
    errors add up over many frames.
    """
    k = np.arange(len(coeffs), dtype=float)
    weights = coeffs * np.maximum(1.0, k * k / max(lam, 1e-300))
    rev = np.cumsum(weights[::-1])[::-1]
    return (2.0 / (1.0 - math.exp(-1.0))) * np.append(rev[1:], 0.0)


def degree_for_tolerance(coeffs: np.ndarray, tolerance: float) -> int:
    """Smallest degree m whose left-out weight is at most ``tolerance``.

    Since ``‖T_k(X) v‖ ≤ ‖v‖`` for a symmetric X with spectrum in [−1, 1], stopping at
    m changes the propagated vector by at most ``tail[m] · ‖v‖``.
    """
    tails = truncation_tails(coeffs)
    ok = np.nonzero(tails <= tolerance)[0]
    return int(ok[0]) if ok.size else len(coeffs) - 1
