"""Compiled sweeps of polynomial propagators for the affine rate ``r(P) = A P + b``.

Both propagators iterate the scaled operator ``X P = P + (2/ρ) r(P)``. With the
affine rate this is the linear map of the *augmented* operator
``(P, 1) ↦ (AP + b, 0)`` applied to ``(P, 1)``: the extra component is an eigenvector
of eigenvalue 0 that every polynomial maps to itself, so the constant part needs no
bookkeeping as long as the polynomial's coefficients sum to one.

* Chebyshev: ``w_0 = P``, ``w_1 = X w_0``, ``w_{k+1} = 2 X w_k − w_{k−1}``.
* Uniformisation (Poisson weights): ``u_{k+1} = X u_k``.

The uniform-diffusion sweeps assume the state holds ``p_in`` inside the channel mask
(the solver enforces it); a neighbour in the mask then contributes ``p_in`` through
the state itself and the stencil needs no mask branches, only a 0/1 ``free`` factor
that freezes masked cells. Everything a sweep reads is passed as an argument, never
captured, so each function compiles once per process (and is cached on disk).
"""

from __future__ import annotations

import numba as nb
import numpy as np

__all__ = [
    "sweep_serial",
    "sweep_parallel",
    "chebyshev_diffusion",
    "poisson_diffusion",
    "chebyshev_combine",
    "poisson_combine",
]

_JIT = dict(cache=True, fastmath=False, nogil=True, boundscheck=False)


@nb.njit(**_JIT)
def _sweep_row(i, w, w_old, acc, free, sd, alpha, beta, ck, p_in, p_out, idx2, idy2):
    """One x row of :func:`sweep_serial`."""
    nx, ny = w.shape
    im = i - 1 if i > 0 else 0
    ip = i + 1 if i < nx - 1 else nx - 1
    # ghost at a Dirichlet face: 2·face − c, written as a·(row value) + b
    al = 1.0 if i > 0 else -1.0
    bl = 0.0 if i > 0 else 2.0 * p_in
    ar = 1.0 if i < nx - 1 else -1.0
    br = 0.0 if i < nx - 1 else 2.0 * p_out
    wl = w[im]
    wr = w[ip]
    wc = w[i]
    wo = w_old[i]
    fr = free[i]
    ac = acc[i]
    if ny == 1:
        c = wc[0]
        lap = (al * wl[0] + bl + ar * wr[0] + br - 2.0 * c) * idx2
        new = alpha * (c + sd * fr[0] * lap) - beta * wo[0]
        wo[0] = new
        ac[0] += ck * new
        return
    c = wc[0]
    lap = (al * wl[0] + bl + ar * wr[0] + br - 2.0 * c) * idx2 + (wc[1] - c) * idy2
    new = alpha * (c + sd * fr[0] * lap) - beta * wo[0]
    wo[0] = new
    ac[0] += ck * new
    for j in range(1, ny - 1):
        c = wc[j]
        lap = (al * wl[j] + bl + ar * wr[j] + br - 2.0 * c) * idx2 + (
            wc[j - 1] + wc[j + 1] - 2.0 * c
        ) * idy2
        new = alpha * (c + sd * fr[j] * lap) - beta * wo[j]
        wo[j] = new
        ac[j] += ck * new
    j = ny - 1
    c = wc[j]
    lap = (al * wl[j] + bl + ar * wr[j] + br - 2.0 * c) * idx2 + (wc[j - 1] - c) * idy2
    new = alpha * (c + sd * fr[j] * lap) - beta * wo[j]
    wo[j] = new
    ac[j] += ck * new


@nb.njit(**_JIT)
def sweep_serial(w, w_old, acc, free, sd, alpha, beta, ck, p_in, p_out, idx2, idy2):
    """``w_old ← α (w + sd·free·∇²w) − β w_old`` and ``acc += ck · w_old``.

    ``sd = s·D`` with the scale s = 2/ρ. The x faces carry the Dirichlet values
    (ghost = 2·face − P), the y faces are sealed (ghost = P). The interior of each
    row is a branch-free loop so that it vectorises.
    """
    for i in range(w.shape[0]):
        _sweep_row(i, w, w_old, acc, free, sd, alpha, beta, ck, p_in, p_out, idx2, idy2)


@nb.njit(parallel=True, **_JIT)
def sweep_parallel(w, w_old, acc, free, sd, alpha, beta, ck, p_in, p_out, idx2, idy2):
    """:func:`sweep_serial` with the x rows spread over threads."""
    for i in nb.prange(w.shape[0]):
        _sweep_row(i, w, w_old, acc, free, sd, alpha, beta, ck, p_in, p_out, idx2, idy2)


@nb.njit(**_JIT)
def chebyshev_diffusion(P, wa, wb, acc, free, sd, coeffs, m, p_in, p_out, idx2, idy2,
                        lo, hi, parallel):
    """Replace P by ``Σ_{k≤m} c_k w_k + (1 − Σ_{k≤m} c_k) P``, clipped to [lo, hi].

    Putting the left-out weight on the initial state makes the result exact for a
    steady P. Returns ``max |w_m − P|`` (iterates stay bounded when the spectral
    bound holds) and the largest correction made by the clipping, both in Pa.
    """
    acc[:, :] = coeffs[0] * P
    wb[:, :] = 0.0
    total = coeffs[0]
    cur = P
    if m >= 1:
        # wb ← X P
        if parallel:
            sweep_parallel(P, wb, acc, free, sd, 1.0, 0.0, coeffs[1], p_in, p_out, idx2, idy2)
        else:
            sweep_serial(P, wb, acc, free, sd, 1.0, 0.0, coeffs[1], p_in, p_out, idx2, idy2)
        total += coeffs[1]
        wa[:, :] = P
        cur, old = wb, wa
        for k in range(2, m + 1):
            if parallel:
                sweep_parallel(cur, old, acc, free, sd, 2.0, 1.0, coeffs[k], p_in, p_out, idx2, idy2)
            else:
                sweep_serial(cur, old, acc, free, sd, 2.0, 1.0, coeffs[k], p_in, p_out, idx2, idy2)
            total += coeffs[k]
            cur, old = old, cur
    return _finish(P, cur, acc, 1.0 - total, lo, hi)


@nb.njit(**_JIT)
def poisson_diffusion(P, wa, wb, acc, free, sd, weights, k0, m, p_in, p_out, idx2, idy2,
                      lo, hi, parallel):
    """Replace P by ``Σ_{k0≤k≤m} p_k X^k P + (1 − Σ p_k) P`` (uniformisation)."""
    acc[:, :] = 0.0
    wb[:, :] = 0.0
    total = 0.0
    cur, nxt = wa, wb
    cur[:, :] = P
    if k0 == 0:
        acc[:, :] = weights[0] * P
        total = weights[0]
    for k in range(1, m + 1):
        ck = weights[k] if k >= k0 else 0.0
        if parallel:
            sweep_parallel(cur, nxt, acc, free, sd, 1.0, 0.0, ck, p_in, p_out, idx2, idy2)
        else:
            sweep_serial(cur, nxt, acc, free, sd, 1.0, 0.0, ck, p_in, p_out, idx2, idy2)
        total += ck
        cur, nxt = nxt, cur
    return _finish(P, cur, acc, 1.0 - total, lo, hi)


@nb.njit(**_JIT)
def _finish(P, last, acc, rest, lo, hi):
    """P ← clip(acc + rest·P, lo, hi); return (max |last − P|, largest clip) before update."""
    nx, ny = P.shape
    spread = 0.0
    clipped = 0.0
    for i in range(nx):
        for j in range(ny):
            dev = abs(last[i, j] - P[i, j])
            if dev > spread or dev != dev:  # keep NaN visible
                spread = dev
            val = acc[i, j] + rest * P[i, j]
            if val < lo:
                clipped = max(clipped, lo - val)
                val = lo
            elif val > hi:
                clipped = max(clipped, val - hi)
                val = hi
            P[i, j] = val
    return spread, clipped


@nb.njit(**_JIT)
def chebyshev_combine(w, rate, w_old, acc, s, alpha, beta, ck):
    """Generic sweep with a precomputed rate: ``w_old ← α(w + s·rate) − β w_old``, ``acc += ck w_old``."""
    nx, ny = w.shape
    for i in range(nx):
        for j in range(ny):
            new = alpha * (w[i, j] + s * rate[i, j]) - beta * w_old[i, j]
            w_old[i, j] = new
            acc[i, j] += ck * new


@nb.njit(**_JIT)
def poisson_combine(w, rate, acc, s, ck):
    """Generic uniformisation sweep: ``w ← w + s·rate`` and ``acc += ck w``."""
    nx, ny = w.shape
    for i in range(nx):
        for j in range(ny):
            new = w[i, j] + s * rate[i, j]
            w[i, j] = new
            acc[i, j] += ck * new


finish = _finish
