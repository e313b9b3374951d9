"""Compiled sweeps of polynomial propagators for the affine rate ``r(P) = A P + b``.

Both propagators iterate the scaled operator ``X P = P + (2/ρ) r(P)``. With the
affine rate this is the linear map of the *augmented* operator
``(P, 1) ↦ (AP + b, 0)`` applied to ``(P, 1)``: the extra component is an eigenvector
of eigenvalue 0 that every polynomial maps to itself, so the constant part needs no
bookkeeping as long as the polynomial's coefficients sum to one.

* Chebyshev: ``w_0 = P``, ``w_1 = X w_0``, ``w_{k+1} = 2 X w_k − w_{k−1}`` (the
  fused diffusion path sums the same series backwards, by Clenshaw's recurrence).
* Uniformisation (Poisson weights): ``u_{k+1} = X u_k``.

The uniform-diffusion sweeps assume the state holds ``p_in`` inside the channel mask
(the solver enforces it); a neighbour in the mask then contributes ``p_in`` through
the state itself and the stencil needs no mask branches, only a select that freezes
masked cells. The Chebyshev path (:func:`clenshaw_sparse`) drops the select too: its
row loop treats every cell as free and reads three arrays only, and the masked and
channel-edge cells (a few per cent of the grid, listed by the solver once per mask)
are corrected afterwards through flat indices; measured 1.72 times less CPU time per
sweep than the masked row loop on the paper's grid, 1.74 times a plain 5-point
stencil (``benchmarks/speed_ratios.py``, floor table).

The channel edge of eq:channeledge (``p_in`` at the distance θ h, coupling ``1/(θ h²)`` instead of the ``1/h²`` the state gives) adds
``extra · (p_in − P)`` with ``extra = Σ (1/θ − 1)/h²`` over a cell's channel faces
(:attr:`PorePressurePDE.edge_extra`, zero away from the channel); in the
augmented recurrences the face value is scaled like the x faces' values, and so is
the channel's content of the iterate. Everything a sweep reads is passed as an argument, never
captured, so each function compiles once per process (and is cached on disk).
"""

from __future__ import annotations

import numba as nb
import numpy as np

__all__ = [
    "load_state",
    "sparse_cells_into",
    "sweep_serial",
    "sweep_parallel",
    "clenshaw_serial",
    "clenshaw_parallel",
    "clenshaw_sparse",
    "chebyshev_diffusion",
    "poisson_diffusion",
    "chebyshev_combine",
    "poisson_combine",
]

_JIT = dict(cache=True, fastmath=False, nogil=True, boundscheck=False)


@nb.njit(**_JIT)
def _sweep_row(i, w, w_old, acc, mask, extra, sd, alpha, beta, ck, p_in, p_out, idx2, idy2):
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
    fr = mask[i]
    ex = extra[i]
    ac = acc[i]
    if ny == 1:
        c = wc[0]
        lap = (al * wl[0] + bl + ar * wr[0] + br - 2.0 * c) * idx2
        new = alpha * (c + (0.0 if fr[0] else sd) * (lap + ex[0] * (p_in - c))) - beta * wo[0]
        wo[0] = new
        ac[0] += ck * new
        return
    c = wc[0]
    lap = (al * wl[0] + bl + ar * wr[0] + br - 2.0 * c) * idx2 + (wc[1] - c) * idy2
    new = alpha * (c + (0.0 if fr[0] else sd) * (lap + ex[0] * (p_in - c))) - beta * wo[0]
    wo[0] = new
    ac[0] += ck * new
    for j in range(1, ny - 1):
        c = wc[j]
        lap = (al * wl[j] + bl + ar * wr[j] + br - 2.0 * c) * idx2 + (
            wc[j - 1] + wc[j + 1] - 2.0 * c
        ) * idy2
        new = alpha * (c + (0.0 if fr[j] else sd) * (lap + ex[j] * (p_in - c))) - beta * wo[j]
        wo[j] = new
        ac[j] += ck * new
    j = ny - 1
    c = wc[j]
    lap = (al * wl[j] + bl + ar * wr[j] + br - 2.0 * c) * idx2 + (wc[j - 1] - c) * idy2
    new = alpha * (c + (0.0 if fr[j] else sd) * (lap + ex[j] * (p_in - c))) - beta * wo[j]
    wo[j] = new
    ac[j] += ck * new


@nb.njit(**_JIT)
def sweep_serial(w, w_old, acc, mask, extra, sd, alpha, beta, ck, p_in, p_out, idx2, idy2):
    """``w_old ← α (w + sd·∇²w) − β w_old`` off the mask, and ``acc += ck · w_old``.

    ``sd = s·D`` with the scale s = 2/ρ. The x faces carry the Dirichlet values
    (ghost = 2·face − P), the y faces are sealed (ghost = P). The interior of each
    row is a branch-free loop so that it vectorises.
    """
    for i in range(w.shape[0]):
        _sweep_row(i, w, w_old, acc, mask, extra, sd, alpha, beta, ck, p_in, p_out, idx2, idy2)


@nb.njit(parallel=True, **_JIT)
def sweep_parallel(w, w_old, acc, mask, extra, sd, alpha, beta, ck, p_in, p_out, idx2, idy2):
    """:func:`sweep_serial` with the x rows spread over threads."""
    for i in nb.prange(w.shape[0]):
        _sweep_row(i, w, w_old, acc, mask, extra, sd, alpha, beta, ck, p_in, p_out, idx2, idy2)


@nb.njit(**_JIT)
def _clenshaw_row(i, v, u, out, mask, extra, a, alpha, sd, p_in, p_out, idx2, idy2):
    """One x row of ``out ← a·v + α(u + sd·∇²u) − out`` (∇² off the mask only)."""
    nx, ny = u.shape
    im = i - 1 if i > 0 else 0
    ip = i + 1 if i < nx - 1 else nx - 1
    al = 1.0 if i > 0 else -1.0
    bl = 0.0 if i > 0 else 2.0 * p_in
    ar = 1.0 if i < nx - 1 else -1.0
    br = 0.0 if i < nx - 1 else 2.0 * p_out
    ul = u[im]
    ur = u[ip]
    uc = u[i]
    vc = v[i]
    oc = out[i]
    mc = mask[i]
    ex = extra[i]
    if ny == 1:
        c = uc[0]
        lap = (al * ul[0] + bl + ar * ur[0] + br - 2.0 * c) * idx2
        oc[0] = a * vc[0] + alpha * (c + (0.0 if mc[0] else sd) * (lap + ex[0] * (p_in - c))) - oc[0]
        return
    c = uc[0]
    lap = (al * ul[0] + bl + ar * ur[0] + br - 2.0 * c) * idx2 + (uc[1] - c) * idy2
    oc[0] = a * vc[0] + alpha * (c + (0.0 if mc[0] else sd) * (lap + ex[0] * (p_in - c))) - oc[0]
    for j in range(1, ny - 1):
        c = uc[j]
        lap = (al * ul[j] + bl + ar * ur[j] + br - 2.0 * c) * idx2 + (
            uc[j - 1] + uc[j + 1] - 2.0 * c
        ) * idy2
        oc[j] = a * vc[j] + alpha * (c + (0.0 if mc[j] else sd) * (lap + ex[j] * (p_in - c))) - oc[j]
    j = ny - 1
    c = uc[j]
    lap = (al * ul[j] + bl + ar * ur[j] + br - 2.0 * c) * idx2 + (uc[j - 1] - c) * idy2
    oc[j] = a * vc[j] + alpha * (c + (0.0 if mc[j] else sd) * (lap + ex[j] * (p_in - c))) - oc[j]


@nb.njit(**_JIT)
def _clenshaw_free_row(i, v, u, out, a, alpha, sd, p_in, p_out, idx2, idy2):
    """One x row of ``out ← a·v + α(u + sd·∇²u) − out`` as if no cell were masked.

    No mask and no channel-edge term: the loop reads three arrays, has no select and
    vectorises; :func:`_clenshaw_fix` then corrects the few masked and edge cells.
    """
    nx, ny = u.shape
    im = i - 1 if i > 0 else 0
    ip = i + 1 if i < nx - 1 else nx - 1
    al = 1.0 if i > 0 else -1.0
    bl = 0.0 if i > 0 else 2.0 * p_in
    ar = 1.0 if i < nx - 1 else -1.0
    br = 0.0 if i < nx - 1 else 2.0 * p_out
    ul = u[im]
    ur = u[ip]
    uc = u[i]
    vc = v[i]
    oc = out[i]
    asd = alpha * sd
    if ny == 1:
        c = uc[0]
        lap = (al * ul[0] + bl + ar * ur[0] + br - 2.0 * c) * idx2
        oc[0] = a * vc[0] + alpha * c + asd * lap - oc[0]
        return
    c = uc[0]
    lap = (al * ul[0] + bl + ar * ur[0] + br - 2.0 * c) * idx2 + (uc[1] - c) * idy2
    oc[0] = a * vc[0] + alpha * c + asd * lap - oc[0]
    for j in range(1, ny - 1):
        c = uc[j]
        lap = (al * ul[j] + bl + ar * ur[j] + br - 2.0 * c) * idx2 + (
            uc[j - 1] + uc[j + 1] - 2.0 * c
        ) * idy2
        oc[j] = a * vc[j] + alpha * c + asd * lap - oc[j]
    j = ny - 1
    c = uc[j]
    lap = (al * ul[j] + bl + ar * ur[j] + br - 2.0 * c) * idx2 + (uc[j - 1] - c) * idy2
    oc[j] = a * vc[j] + alpha * c + asd * lap - oc[j]


@nb.njit(**_JIT)
def _clenshaw_fix(v, u, out, saved, masked, edges, edge_extra, a, alpha, sd, p_in):
    """Correct :func:`_clenshaw_free_row`'s result on the masked and the edge cells.

    A masked cell is frozen (X is the identity there): ``out = a·v + α u − out_old``
    with ``out_old`` from ``saved``, gathered before the sweep, so the value is
    exactly that of the masked stencil. A free cell beside the channel adds the
    edge coupling ``α sd · extra · (p_in − u)`` of eq:channeledge. The arrays are
    C-contiguous and read through flat views: the flat indices then need no integer
    division, which cost more than the corrections themselves.
    """
    n = u.size
    vf = v.reshape(n)
    uf = u.reshape(n)
    of = out.reshape(n)
    for k in range(masked.size):
        c = masked[k]
        of[c] = a * vf[c] + alpha * uf[c] - saved[k]
    asd = alpha * sd
    for k in range(edges.size):
        c = edges[k]
        of[c] += asd * edge_extra[k] * (p_in - uf[c])


@nb.njit(**_JIT)
def _gather(out, masked, saved):
    of = out.reshape(out.size)
    for k in range(masked.size):
        saved[k] = of[masked[k]]


@nb.njit(**_JIT)
def sparse_cells_into(mask, extra, masked, edges, edge_extra):
    """Fill the lists of :func:`_sparse_cells` into buffers of ``mask.size`` entries.

    One pass over the grid and no allocation; returns ``(n_masked, n_edges)``, the
    lengths of the filled heads of ``masked`` and of ``edges``/``edge_extra``.
    """
    nx, ny = mask.shape
    n_mask = 0
    n_edge = 0
    for i in range(nx):
        for j in range(ny):
            if mask[i, j]:
                masked[n_mask] = i * ny + j
                n_mask += 1
            elif extra[i, j] != 0.0:
                edges[n_edge] = i * ny + j
                edge_extra[n_edge] = extra[i, j]
                n_edge += 1
    return n_mask, n_edge


@nb.njit(**_JIT)
def _sparse_cells(mask, extra):
    """Flat indices of the masked cells, and of the free cells with a channel edge."""
    n = mask.size
    masked = np.empty(n, dtype=np.int64)
    edges = np.empty(n, dtype=np.int64)
    edge_extra = np.empty(n)
    n_mask, n_edge = sparse_cells_into(mask, extra, masked, edges, edge_extra)
    return masked[:n_mask].copy(), edges[:n_edge].copy(), edge_extra[:n_edge].copy()


@nb.njit(**_JIT)
def load_state(src, P, mask, p_in):
    """``P ← src`` with ``p_in`` in the mask; ``(all finite, min P, max P)``.

    One pass instead of a copy, a finiteness test, the mask select and two
    reductions; the finiteness is that of ``src`` (the state as given).
    """
    nx, ny = P.shape
    finite = True
    lo = np.inf
    hi = -np.inf
    for i in range(nx):
        for j in range(ny):
            v = src[i, j]
            if not np.isfinite(v):
                finite = False
            if mask[i, j]:
                v = p_in
            P[i, j] = v
            if v < lo:
                lo = v
            if v > hi:
                hi = v
    return finite, lo, hi


@nb.njit(**_JIT)
def clenshaw_sparse(v, u, out, masked, edges, edge_extra, saved, a, alpha, sd, p_in, p_out,
                    idx2, idy2, parallel):
    """One Clenshaw step ``out ← a·v + α X u − out``: free-row loop plus sparse fix-up.

    Same result as :func:`clenshaw_serial` (to rounding) at about the cost of a plain
    stencil: the mask and the channel edge touch a few per cent of the cells, so they
    are applied afterwards to those cells only (``masked``, ``edges`` from
    :func:`_sparse_cells`; ``saved`` holds one value per masked cell).
    """
    _gather(out, masked, saved)
    if parallel:
        _clenshaw_free_parallel(v, u, out, a, alpha, sd, p_in, p_out, idx2, idy2)
    else:
        _clenshaw_free_serial(v, u, out, a, alpha, sd, p_in, p_out, idx2, idy2)
    _clenshaw_fix(v, u, out, saved, masked, edges, edge_extra, a, alpha, sd, p_in)


@nb.njit(**_JIT)
def _clenshaw_free_serial(v, u, out, a, alpha, sd, p_in, p_out, idx2, idy2):
    """All rows of :func:`_clenshaw_free_row` in one loop nest, the same arithmetic.

    Written out rather than calling the row function: each call pays the reference
    counting of its arrays, and on the paper's grid that was a fifth of the sweep.
    The interior rows (neither x face) drop the ghost factors, which are 1 and 0 there
    (the same values; at most the sign of a zero can differ).
    """
    nx, ny = u.shape
    asd = alpha * sd
    for i in range(nx):
        im = i - 1 if i > 0 else 0
        ip = i + 1 if i < nx - 1 else nx - 1
        al = 1.0 if i > 0 else -1.0
        bl = 0.0 if i > 0 else 2.0 * p_in
        ar = 1.0 if i < nx - 1 else -1.0
        br = 0.0 if i < nx - 1 else 2.0 * p_out
        if ny == 1:
            c = u[i, 0]
            lap = (al * u[im, 0] + bl + ar * u[ip, 0] + br - 2.0 * c) * idx2
            out[i, 0] = a * v[i, 0] + alpha * c + asd * lap - out[i, 0]
            continue
        c = u[i, 0]
        lap = (al * u[im, 0] + bl + ar * u[ip, 0] + br - 2.0 * c) * idx2 + (u[i, 1] - c) * idy2
        out[i, 0] = a * v[i, 0] + alpha * c + asd * lap - out[i, 0]
        if 0 < i < nx - 1:
            for j in range(1, ny - 1):
                c = u[i, j]
                lap = (u[im, j] + u[ip, j] - 2.0 * c) * idx2 + (
                    u[i, j - 1] + u[i, j + 1] - 2.0 * c
                ) * idy2
                out[i, j] = a * v[i, j] + alpha * c + asd * lap - out[i, j]
        else:
            for j in range(1, ny - 1):
                c = u[i, j]
                lap = (al * u[im, j] + bl + ar * u[ip, j] + br - 2.0 * c) * idx2 + (
                    u[i, j - 1] + u[i, j + 1] - 2.0 * c
                ) * idy2
                out[i, j] = a * v[i, j] + alpha * c + asd * lap - out[i, j]
        j = ny - 1
        c = u[i, j]
        lap = (al * u[im, j] + bl + ar * u[ip, j] + br - 2.0 * c) * idx2 + (u[i, j - 1] - c) * idy2
        out[i, j] = a * v[i, j] + alpha * c + asd * lap - out[i, j]


@nb.njit(parallel=True, **_JIT)
def _clenshaw_free_parallel(v, u, out, a, alpha, sd, p_in, p_out, idx2, idy2):
    for i in nb.prange(u.shape[0]):
        _clenshaw_free_row(i, v, u, out, a, alpha, sd, p_in, p_out, idx2, idy2)


@nb.njit(**_JIT)
def clenshaw_serial(v, u, out, mask, extra, a, alpha, sd, p_in, p_out, idx2, idy2):
    """One Clenshaw step ``out ← a·v + α X u − out`` over the grid."""
    for i in range(u.shape[0]):
        _clenshaw_row(i, v, u, out, mask, extra, a, alpha, sd, p_in, p_out, idx2, idy2)


@nb.njit(parallel=True, **_JIT)
def clenshaw_parallel(v, u, out, mask, extra, a, alpha, sd, p_in, p_out, idx2, idy2):
    """:func:`clenshaw_serial` with the x rows spread over threads."""
    for i in nb.prange(u.shape[0]):
        _clenshaw_row(i, v, u, out, mask, extra, a, alpha, sd, p_in, p_out, idx2, idy2)


@nb.njit(**_JIT)
def chebyshev_diffusion(P, wa, wb, acc, masked, edges, edge_extra, saved, sd, coeffs, m, p_in,
                        p_out, idx2, idy2, lo, hi, parallel):
    """Replace P by ``Σ_{k≤m} c_k T_k(X) P + (1 − Σ_{k≤m} c_k) P``, clipped to [lo, hi].

    Clenshaw's backward recurrence ``b_k = c_k P + 2X b_{k+1} − b_{k+2}`` needs one
    stored vector less per sweep than the forward three-term recurrence. Each ``b_k``
    is an augmented vector ``(u_k, β_k)`` whose constant part obeys the same
    recurrence with scalars, ``β_k = c_k + 2β_{k+1} − β_{k+2}``; X applied to it
    scales the face values by ``β_{k+1}`` (and the mask holds ``β_k p_in``, as it
    should, because X is the identity there). Putting the left-out weight on the
    initial state makes the result exact for a steady P.

    Returns ``(0.0, clip)``: the first slot (iterate growth) is only measured by the
    forward recurrence of the generic path; here the rate is symmetric and the bound
    is a theorem. ``clip`` is the largest correction made by the clipping [Pa].

    ``masked``, ``edges`` and ``edge_extra`` list the masked and the channel-edge
    cells (:func:`sparse_cells_into`; the mask is fixed over the interval, so the
    solver lists them once per mask), ``saved`` has room for one value per masked cell.
    """
    total = 0.0
    for k in range(m + 1):
        total += coeffs[k]
    if m == 0:
        acc[:, :] = coeffs[0] * P
        return _finish(P, P, acc, 1.0 - total, lo, hi)
    # b_{m+1} = b_{m+2} = 0
    b1 = wa  # b_{k+1}
    b2 = wb  # b_{k+2}, overwritten by b_k
    b1[:, :] = 0.0
    b2[:, :] = 0.0
    beta1 = 0.0
    beta2 = 0.0
    for k in range(m, 0, -1):
        clenshaw_sparse(P, b1, b2, masked, edges, edge_extra, saved, coeffs[k], 2.0, sd,
                        beta1 * p_in, beta1 * p_out, idx2, idy2, parallel)
        beta0 = coeffs[k] + 2.0 * beta1 - beta2
        b1, b2 = b2, b1
        beta2 = beta1
        beta1 = beta0
    # S = c_0 P + X b_1 − b_2
    clenshaw_sparse(P, b1, b2, masked, edges, edge_extra, saved, coeffs[0], 1.0, sd,
                    beta1 * p_in, beta1 * p_out, idx2, idy2, parallel)
    return 0.0, _sum_clip(P, b2, 1.0 - total, lo, hi)


@nb.njit(**_JIT)
def poisson_diffusion(P, wa, wb, acc, mask, extra, sd, weights, k0, m, p_in, p_out, idx2, idy2,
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
            sweep_parallel(cur, nxt, acc, mask, extra, sd, 1.0, 0.0, ck, p_in, p_out, idx2, idy2)
        else:
            sweep_serial(cur, nxt, acc, mask, extra, sd, 1.0, 0.0, ck, p_in, p_out, idx2, idy2)
        total += ck
        cur, nxt = nxt, cur
    return _finish(P, cur, acc, 1.0 - total, lo, hi)


@nb.njit(**_JIT)
def _sum_clip(P, acc, rest, lo, hi):
    """P ← clip(acc + rest·P, lo, hi), the values of :func:`_finish`; returns the clip.

    Without the iterate spread, which the Clenshaw path does not use.
    """
    nx, ny = P.shape
    clipped = 0.0
    for i in range(nx):
        for j in range(ny):
            val = acc[i, j] + rest * P[i, j]
            if val < lo:
                clipped = max(clipped, lo - val)
                val = lo
            elif val > hi:
                clipped = max(clipped, val - hi)
                val = hi
            P[i, j] = val
    return clipped


@nb.njit(**_JIT)
def _finish(P, last, acc, rest, lo, hi):
    """P ← clip(acc + rest·P, lo, hi).

    Returns ``max |last − P|`` (taken before the update; NaN if any result is NaN)
    and the largest correction made by the clipping.
    """
    nx, ny = P.shape
    spread = 0.0
    clipped = 0.0
    for i in range(nx):
        for j in range(ny):
            dev = abs(last[i, j] - P[i, j])
            if dev > spread or dev != dev:  # keep NaN visible
                spread = dev
            val = acc[i, j] + rest * P[i, j]
            if val != val:
                spread = val  # NaN: reported through the growth check
            elif val < lo:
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
