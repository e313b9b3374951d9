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

The Chebyshev kernels are generic in the dtype: given float32 arrays and float32
scalars (:func:`chebyshev_diffusion_single`) the whole loop runs in float32, twice
the values per vector register and half the bytes per cell. They write ``2·c`` as
``c + c`` because a float64 literal would promote the loop to double; in float64
both are exact, so that path keeps its bits.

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
    "chebyshev_diffusion_single",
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
        lap = (al * ul[0] + bl + ar * ur[0] + br - (c + c)) * idx2
        oc[0] = a * vc[0] + alpha * c + asd * lap - oc[0]
        return
    c = uc[0]
    lap = (al * ul[0] + bl + ar * ur[0] + br - (c + c)) * idx2 + (uc[1] - c) * idy2
    oc[0] = a * vc[0] + alpha * c + asd * lap - oc[0]
    for j in range(1, ny - 1):
        c = uc[j]
        lap = (al * ul[j] + bl + ar * ur[j] + br - (c + c)) * idx2 + (
            uc[j - 1] + uc[j + 1] - (c + c)
        ) * idy2
        oc[j] = a * vc[j] + alpha * c + asd * lap - oc[j]
    j = ny - 1
    c = uc[j]
    lap = (al * ul[j] + bl + ar * ur[j] + br - (c + c)) * idx2 + (uc[j - 1] - c) * idy2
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
            lap = (al * u[im, 0] + bl + ar * u[ip, 0] + br - (c + c)) * idx2
            out[i, 0] = a * v[i, 0] + alpha * c + asd * lap - out[i, 0]
            continue
        c = u[i, 0]
        lap = (al * u[im, 0] + bl + ar * u[ip, 0] + br - (c + c)) * idx2 + (u[i, 1] - c) * idy2
        out[i, 0] = a * v[i, 0] + alpha * c + asd * lap - out[i, 0]
        if 0 < i < nx - 1:
            for j in range(1, ny - 1):
                c = u[i, j]
                lap = (u[im, j] + u[ip, j] - (c + c)) * idx2 + (
                    u[i, j - 1] + u[i, j + 1] - (c + c)
                ) * idy2
                out[i, j] = a * v[i, j] + alpha * c + asd * lap - out[i, j]
        else:
            for j in range(1, ny - 1):
                c = u[i, j]
                lap = (al * u[im, j] + bl + ar * u[ip, j] + br - (c + c)) * idx2 + (
                    u[i, j - 1] + u[i, j + 1] - (c + c)
                ) * idy2
                out[i, j] = a * v[i, j] + alpha * c + asd * lap - out[i, j]
        j = ny - 1
        c = u[i, j]
        lap = (al * u[im, j] + bl + ar * u[ip, j] + br - (c + c)) * idx2 + (u[i, j - 1] - c) * idy2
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
def row_pointers(flat, nx, ny, ptr):
    """``ptr[i] … ptr[i+1]`` are the entries of ``flat`` (sorted flat indices) in row i.

    The lists of :func:`sparse_cells_into` are in row-major order, so one pass fills
    the ``nx + 1`` pointers; the fused sweeps then fix a row's cells right after the row.
    """
    k = 0
    for i in range(nx):
        ptr[i] = k
        end = (i + 1) * ny
        while k < flat.size and flat[k] < end:
            k += 1
    ptr[nx] = k


@nb.njit(**_JIT)
def _step_rows(r0, r1, g0, v, u, out, nx, a, alpha, asd, p_in, p_out, idx2, idy2, masked, mptr,
               edges, eptr, edge_extra, rsaved):
    """Rows ``r0 … r1−1`` of :func:`clenshaw_sparse`, in rows ``r − g0`` of ``u`` and ``out``.

    The arithmetic of :func:`_clenshaw_free_serial` and :func:`_clenshaw_fix` cell by
    cell, so the values are the same bits; the fix of a row reads ``v`` and ``u`` of
    that row only, hence it can follow the row instead of the whole sweep. ``rsaved``
    has room for a row's masked cells.
    """
    ny = u.shape[1]
    for gi in range(r0, r1):
        li = gi - g0
        base = gi * ny
        k0 = mptr[gi]
        k1 = mptr[gi + 1]
        for k in range(k0, k1):
            rsaved[k - k0] = out[li, masked[k] - base]
        im = li - 1 if gi > 0 else li
        ip = li + 1 if gi < nx - 1 else li
        al = 1.0 if gi > 0 else -1.0
        bl = 0.0 if gi > 0 else 2.0 * p_in
        ar = 1.0 if gi < nx - 1 else -1.0
        br = 0.0 if gi < nx - 1 else 2.0 * p_out
        if ny == 1:
            c = u[li, 0]
            lap = (al * u[im, 0] + bl + ar * u[ip, 0] + br - (c + c)) * idx2
            out[li, 0] = a * v[gi, 0] + alpha * c + asd * lap - out[li, 0]
        else:
            c = u[li, 0]
            lap = (al * u[im, 0] + bl + ar * u[ip, 0] + br - (c + c)) * idx2 + (
                u[li, 1] - c) * idy2
            out[li, 0] = a * v[gi, 0] + alpha * c + asd * lap - out[li, 0]
            if 0 < gi < nx - 1:
                for j in range(1, ny - 1):
                    c = u[li, j]
                    lap = (u[im, j] + u[ip, j] - (c + c)) * idx2 + (
                        u[li, j - 1] + u[li, j + 1] - (c + c)
                    ) * idy2
                    out[li, j] = a * v[gi, j] + alpha * c + asd * lap - out[li, j]
            else:
                for j in range(1, ny - 1):
                    c = u[li, j]
                    lap = (al * u[im, j] + bl + ar * u[ip, j] + br - (c + c)) * idx2 + (
                        u[li, j - 1] + u[li, j + 1] - (c + c)
                    ) * idy2
                    out[li, j] = a * v[gi, j] + alpha * c + asd * lap - out[li, j]
            j = ny - 1
            c = u[li, j]
            lap = (al * u[im, j] + bl + ar * u[ip, j] + br - (c + c)) * idx2 + (
                u[li, j - 1] - c) * idy2
            out[li, j] = a * v[gi, j] + alpha * c + asd * lap - out[li, j]
        for k in range(k0, k1):
            j = masked[k] - base
            out[li, j] = a * v[gi, j] + alpha * u[li, j] - rsaved[k - k0]
        for k in range(eptr[gi], eptr[gi + 1]):
            j = edges[k] - base
            out[li, j] += asd * edge_extra[k] * (p_in - u[li, j])


@nb.njit(**_JIT)
def _wavefront(v, pa, pb, g0, g1, nx, j0, n, chunk, st_a, st_alpha, st_asd, st_pin, st_pout,
               idx2, idy2, masked, mptr, edges, eptr, edge_extra, rsaved):
    """Steps ``j0 … j0+n−1`` of the recurrence in one pass over the rows ``g0 … g1−1``.

    ``pa``, ``pb`` hold those rows (local row = grid row − g0); step j reads ``pa`` and
    overwrites ``pb`` if j is even, the reverse if odd. The rows go in chunks of
    ``chunk``, and step l of the pass runs l chunks behind step 0: on a row it needs
    step l−1 on that row and its two neighbours (made in this or an earlier
    iteration) and step l−2 on that row, which only step l overwrites, and no later
    chunk of step l−1 reads rows below the chunk of step l, so all steps work in
    place. Away from the grid's x faces a step loses one row at each end of the band
    (its neighbour there is unknown): after n steps the rows ``g0+n … g1−n−1`` are exact.
    """
    n_chunks = (g1 - g0 + chunk - 1) // chunk
    for q in range(n_chunks + n - 1):
        for l in range(n):
            lo = g0 + l + 1 if g0 > 0 else 0
            hi = g1 - l - 1 if g1 < nx else nx
            r0 = max(g0 + (q - l) * chunk, lo)
            r1 = min(g0 + (q - l + 1) * chunk, hi)
            if g0 + (q - l + 1) * chunk <= lo:
                break  # the chunk falls and lo rises with l
            if r0 >= r1:
                continue
            j = j0 + l
            if j % 2 == 0:
                _step_rows(r0, r1, g0, v, pa, pb, nx, st_a[j], st_alpha[j], st_asd[j], st_pin[j],
                           st_pout[j], idx2, idy2, masked, mptr, edges, eptr, edge_extra, rsaved)
            else:
                _step_rows(r0, r1, g0, v, pb, pa, nx, st_a[j], st_alpha[j], st_asd[j], st_pin[j],
                           st_pout[j], idx2, idy2, masked, mptr, edges, eptr, edge_extra, rsaved)


@nb.njit(parallel=True, **_JIT)
def _blocks_parallel(v, pa_all, pb_all, exch, rs_all, result, bounds, depth, chunk, j0, n,
                     parity, st_a, st_alpha, st_asd, st_pin, st_pout, idx2, idy2, masked, mptr,
                     edges, eptr, edge_extra):
    """Steps ``j0 … j0+n−1`` (``n ≤ depth``) on fixed row blocks, one parallel region.

    Block b owns the grid rows ``bounds[b] … bounds[b+1]−1`` and keeps them with
    ``depth`` rows of halo on each side in its own ``pa_all[b]``, ``pb_all[b]`` for the
    whole recurrence. A region takes the halo from the neighbours' border rows of the
    previous region (``exch[1 − parity]``), makes its n steps on the band (the halo
    rows are made too, redundantly, as far as they stay exact: :func:`_wavefront`) and
    publishes its own border rows to ``exch[parity]``; the two copies of ``exch``
    keep a block from overwriting rows its neighbour is still reading. With
    ``result`` of non-zero size, the block's rows of the last step are copied there.
    """
    nx = v.shape[0]
    n_blocks = bounds.size - 1
    for b in nb.prange(n_blocks):
        s = bounds[b]
        e = bounds[b + 1]
        g0 = max(0, s - depth)
        g1 = min(nx, e + depth)
        pa = pa_all[b]
        pb = pb_all[b]
        if j0 > 0:
            q = 1 - parity
            if b > 0:
                pa[: s - g0] = exch[q, b - 1, 1, 0]
                pb[: s - g0] = exch[q, b - 1, 1, 1]
            if b < n_blocks - 1:
                pa[e - g0 : g1 - g0] = exch[q, b + 1, 0, 0]
                pb[e - g0 : g1 - g0] = exch[q, b + 1, 0, 1]
        _wavefront(v, pa, pb, g0, g1, nx, j0, n, chunk, st_a, st_alpha, st_asd, st_pin, st_pout,
                   idx2, idy2, masked, mptr, edges, eptr, edge_extra, rs_all[b])
        exch[parity, b, 0, 0] = pa[s - g0 : s - g0 + depth]
        exch[parity, b, 0, 1] = pb[s - g0 : s - g0 + depth]
        exch[parity, b, 1, 0] = pa[e - g0 - depth : e - g0]
        exch[parity, b, 1, 1] = pb[e - g0 - depth : e - g0]
        if result.size > 0:
            last = pb if (j0 + n - 1) % 2 == 0 else pa
            result[s:e] = last[s - g0 : e - g0]


@nb.njit(**_JIT)
def chebyshev_diffusion(P, wa, wb, acc, masked, edges, edge_extra, saved, sd, coeffs, m, p_in,
                        p_out, idx2, idy2, lo, hi, threads, depth=8, chunk=16):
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

    ``threads`` (int): the number of row blocks, one per thread (1: serial, one
    :func:`clenshaw_sparse` pass per step). On several, each block keeps its rows
    for the whole recurrence and the blocks meet once per ``depth`` steps, one
    parallel region each (:func:`_blocks_parallel`), instead of once per step; each
    region makes its ``depth`` steps in one pass over the block, in chunks of
    ``chunk`` rows (:func:`_wavefront`). The values are those of the serial path,
    bit for bit.
    """
    total = 0.0
    for k in range(m + 1):
        total += coeffs[k]
    if m == 0:
        acc[:, :] = coeffs[0] * P
        return _finish(P, P, acc, 1.0 - total, lo, hi)
    st_a, st_alpha, st_asd, st_pin, st_pout = _clenshaw_schedule(coeffs, m, sd, p_in, p_out)
    result = _clenshaw_run(P, wa, wb, masked, edges, edge_extra, saved, sd, st_a, st_alpha,
                           st_asd, st_pin, st_pout, idx2, idy2, threads, depth, chunk)
    return 0.0, _sum_clip(P, result, 1.0 - total, lo, hi)


@nb.njit(**_JIT)
def chebyshev_diffusion_single(P, V, wa, wb, masked, edges, edge_extra, saved, sd, coeffs, m,
                               p_in, p_out, idx2, idy2, lo, hi, threads, depth=8, chunk=16):
    """:func:`chebyshev_diffusion` with the recurrence in single precision.

    ``V``, ``wa``, ``wb``, ``edge_extra`` and ``saved`` are float32 (``V`` receives
    P − (p_in + p_out)/2); P stays float64 and the left-out weight is added to it in
    double, so only the polynomial's sum is rounded to float32: about 6e-8 of the
    value range per operation. Half the bytes per cell make a sweep 1.4 times cheaper
    on the paper's grid (29.1 against 41.8 µs; ``benchmarks/speed_ratios.py``, floor
    table). The solver uses it where the tolerance leaves room for that round-off
    (:class:`~pde_granular.solvers.exponential.ExponentialSolver`, ``precision``).
    """
    total = 0.0
    for k in range(m + 1):
        total += coeffs[k]
    if m == 0:
        return 0.0, _sum_clip(P, P, 0.0, lo, hi)
    # the recurrence runs on V = P − shift, the affine system of the same rate with
    # the face values p_in − shift, p_out − shift: far from the channel P decays
    # towards p_out through every magnitude, and float32 numbers below 1.2e-38 are
    # subnormal, which processors handle far slower; shifted, those cells hold
    # −(p_in − p_out)/2 and nothing the recurrence forms comes near that range.
    shift = 0.5 * (p_in + p_out)
    nx, ny = P.shape
    for i in range(nx):
        for j in range(ny):
            V[i, j] = P[i, j] - shift
    st_a, st_alpha, st_asd, st_pin, st_pout = _clenshaw_schedule(coeffs, m, sd, p_in - shift,
                                                                 p_out - shift)
    # every scalar in float32 too: one double operand would promote the whole loop
    result = _clenshaw_run(V, wa, wb, masked, edges, edge_extra, saved, np.float32(sd),
                           st_a.astype(np.float32), st_alpha.astype(np.float32),
                           st_asd.astype(np.float32), st_pin.astype(np.float32),
                           st_pout.astype(np.float32), np.float32(idx2), np.float32(idy2),
                           threads, depth, chunk)
    # P + Σ c_k T_k(X)(P − shift) … with the weights summing to one: the shift returns
    # with the weight the polynomial carries, total
    return 0.0, _sum_clip(P, result, 1.0 - total, lo, hi, total * shift)


@nb.njit(**_JIT)
def _clenshaw_schedule(coeffs, m, sd, p_in, p_out):
    """Per-step scalars of the Clenshaw recurrence (``m ≥ 1``), float64.

    Step j = 0 … m: ``b_k`` for k = m … 1, then the sum S with α = 1
    (``S = c_0 P + X b_1 − b_2``); X of step j scales the faces by ``β_{k+1}``.
    Returns ``(a, α, α·sd, β p_in, β p_out)`` per step.
    """
    n_steps = m + 1
    st_a = np.empty(n_steps)
    st_alpha = np.empty(n_steps)
    st_beta = np.empty(n_steps)
    beta1 = 0.0
    beta2 = 0.0
    for j in range(m):
        k = m - j
        st_a[j] = coeffs[k]
        st_alpha[j] = 2.0
        st_beta[j] = beta1
        beta0 = coeffs[k] + 2.0 * beta1 - beta2
        beta2 = beta1
        beta1 = beta0
    st_a[m] = coeffs[0]
    st_alpha[m] = 1.0
    st_beta[m] = beta1
    return st_a, st_alpha, st_alpha * sd, st_beta * p_in, st_beta * p_out


@nb.njit(**_JIT)
def _clenshaw_run(V, wa, wb, masked, edges, edge_extra, saved, sd, st_a, st_alpha, st_asd,
                  st_pin, st_pout, idx2, idy2, threads, depth, chunk):
    """The m + 1 steps of the schedule on V; returns the buffer (wa or wb) holding S.

    In V's precision throughout: all arrays and scalars share its dtype.
    """
    n_steps = st_a.size
    m = n_steps - 1
    nx, ny = V.shape
    mptr = np.empty(nx + 1, dtype=np.int64)
    eptr = np.empty(nx + 1, dtype=np.int64)
    row_pointers(masked, nx, ny, mptr)
    row_pointers(edges, nx, ny, eptr)
    # (the count is an argument: numba.get_num_threads here would stop the disk cache);
    # a block needs at least depth rows, the halo it lends its neighbours
    depth = max(1, min(depth, n_steps))
    n_blocks = max(1, min(threads, nx // depth))
    # b_{m+1} = b_{m+2} = 0 (also the parallel path's zeroed buffers)
    if n_blocks == 1:
        # on one thread a pass per step is the fastest (measured against the
        # wavefront of _wavefront, which spends on its per-row calls what it saves
        # in passes over the grid)
        b1 = wa  # b_{k+1}
        b2 = wb  # b_{k+2}, overwritten by b_k
        b1[:, :] = 0.0
        b2[:, :] = 0.0
        for j in range(n_steps):
            clenshaw_sparse(V, b1, b2, masked, edges, edge_extra, saved, st_a[j], st_alpha[j],
                            sd, st_pin[j], st_pout[j], idx2, idy2, False)
            if j < m:
                b1, b2 = b2, b1
        return b2
    bounds = np.empty(n_blocks + 1, dtype=np.int64)
    for b in range(n_blocks + 1):
        bounds[b] = (b * nx) // n_blocks
    rows = 0
    for b in range(n_blocks):
        rows = max(rows, bounds[b + 1] - bounds[b] + 2 * depth)
    pa_all = np.zeros((n_blocks, rows, ny), V.dtype)
    pb_all = np.zeros((n_blocks, rows, ny), V.dtype)
    exch = np.empty((2, n_blocks, 2, 2, depth, ny), V.dtype)
    rs_all = np.empty((n_blocks, ny), V.dtype)
    none = wa[:0]
    j0 = 0
    parity = 0
    while j0 < n_steps:
        n = min(depth, n_steps - j0)
        _blocks_parallel(V, pa_all, pb_all, exch, rs_all, wa if j0 + n == n_steps else none,
                         bounds, depth, chunk, j0, n, parity, st_a, st_alpha, st_asd, st_pin,
                         st_pout, idx2, idy2, masked, mptr, edges, eptr, edge_extra)
        j0 += n
        parity = 1 - parity
    return wa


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
def _sum_clip(P, acc, rest, lo, hi, offset=0.0):
    """P ← clip(acc + rest·P (+ offset), lo, hi), the values of :func:`_finish`.

    Returns the clip. Without the iterate spread, which the Clenshaw path does not
    use; ``offset`` is added only where it is non-zero, so the default keeps the bits.
    """
    nx, ny = P.shape
    clipped = 0.0
    for i in range(nx):
        for j in range(ny):
            val = acc[i, j] + rest * P[i, j]
            if offset != 0.0:
                val += offset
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
