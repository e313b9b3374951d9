"""Reliability-guided propagation of subset solutions over the correlation grid.

Starting from solved points (seeds, or a warm start), the unsolved neighbours of the
best-correlated solved points are solved next, each starting from the warp of that
neighbour shifted by its own gradient (``u + u_x Δx + u_y Δy``). A max-heap keyed by
the provider's ZNCC orders the work. Strict one-at-a-time order would leave one of the
two cores idle, so the heap is drained in batches of ``batch_size`` candidates that
are solved in parallel; within a batch the order is still best-first, and a batch is
small compared with the grid, so the path through the packing follows the same
reliability order up to a short lag. A point whose solution fails may be retried from
another neighbour, up to ``max_attempts`` times.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from .icgn import N_PARAMS, OK, solve_points

__all__ = ["propagate"]

PENDING = 0
SOLVED = 1
IN_BATCH = 2
FAILED = 3
INVALID = -1


@nb.njit(cache=True)
def shift_warp(p, ddx, ddy, out):
    """Warp of a neighbour ``(ddx, ddy)`` px away by Taylor expansion of ``p``.

    Layout of :data:`~trackers.dic.icgn.N_PARAMS`; the second-order slots are zero
    for first-order results, so the same formula serves both.
    """
    hx2 = 0.5 * ddx * ddx
    hy2 = 0.5 * ddy * ddy
    xy = ddx * ddy
    out[0] = p[0] + p[1] * ddx + p[2] * ddy + p[6] * hx2 + p[7] * xy + p[8] * hy2
    out[3] = p[3] + p[4] * ddx + p[5] * ddy + p[9] * hx2 + p[10] * xy + p[11] * hy2
    out[1] = p[1] + p[6] * ddx + p[7] * ddy
    out[2] = p[2] + p[7] * ddx + p[8] * ddy
    out[4] = p[4] + p[9] * ddx + p[10] * ddy
    out[5] = p[5] + p[10] * ddx + p[11] * ddy
    for j in range(6, p.size):
        out[j] = p[j]


@nb.njit(cache=True)
def _push(keys, cand, prov, size, key, c, q):
    i = size
    keys[i] = key
    cand[i] = c
    prov[i] = q
    while i > 0:
        parent = (i - 1) // 2
        if keys[parent] >= keys[i]:
            break
        keys[parent], keys[i] = keys[i], keys[parent]
        cand[parent], cand[i] = cand[i], cand[parent]
        prov[parent], prov[i] = prov[i], prov[parent]
        i = parent
    return size + 1


@nb.njit(cache=True)
def _pop(keys, cand, prov, size):
    c = cand[0]
    q = prov[0]
    size -= 1
    keys[0] = keys[size]
    cand[0] = cand[size]
    prov[0] = prov[size]
    i = 0
    while True:
        left = 2 * i + 1
        if left >= size:
            break
        best = left
        if left + 1 < size and keys[left + 1] > keys[left]:
            best = left + 1
        if keys[i] >= keys[best]:
            break
        keys[best], keys[i] = keys[i], keys[best]
        cand[best], cand[i] = cand[i], cand[best]
        prov[best], prov[i] = prov[i], prov[best]
        i = best
    return c, q, size


@nb.njit(cache=True)
def _push_neighbours(idx, nxg, nyg, state, zncc, keys, cand, prov, size):
    iy = idx // nxg
    ix = idx - iy * nxg
    key = zncc[idx]
    if ix > 0 and state[idx - 1] == PENDING and size < keys.size:
        size = _push(keys, cand, prov, size, key, idx - 1, idx)
    if ix < nxg - 1 and state[idx + 1] == PENDING and size < keys.size:
        size = _push(keys, cand, prov, size, key, idx + 1, idx)
    if iy > 0 and state[idx - nxg] == PENDING and size < keys.size:
        size = _push(keys, cand, prov, size, key, idx - nxg, idx)
    if iy < nyg - 1 and state[idx + nxg] == PENDING and size < keys.size:
        size = _push(keys, cand, prov, size, key, idx + nxg, idx)
    return size


@nb.njit(cache=True)
def propagate(
    ref, grad_x, grad_y, roi, coef, order, centres_x, centres_y, off_x, off_y,
    min_points, min_variance, shape_order, max_iterations, tolerance, min_correlation,
    state, attempts, params, zncc, status, iterations, batch_size, max_attempts,
    n_threads,
):
    """Grow the solved region from every point with ``state == SOLVED``.

    Arrays are indexed by the flat grid index ``iy * nx + ix`` and updated in place.
    Returns the number of subsets solved (successfully or not).
    """
    nxg = centres_x.size
    nyg = centres_y.size
    npts = nxg * nyg
    cap = 4 * npts * max_attempts + 16
    keys = np.empty(cap)
    cand = np.empty(cap, dtype=np.int64)
    prov = np.empty(cap, dtype=np.int64)
    size = 0
    for idx in range(npts):
        if state[idx] == SOLVED:
            size = _push_neighbours(idx, nxg, nyg, state, zncc, keys, cand, prov, size)
    batch = np.empty(batch_size, dtype=np.int64)
    guesses = np.empty((batch_size, N_PARAMS))
    n_solved = 0
    step_x = centres_x[1] - centres_x[0] if nxg > 1 else 1
    step_y = centres_y[1] - centres_y[0] if nyg > 1 else 1
    while size > 0:
        nbatch = 0
        while size > 0 and nbatch < batch_size:
            c, q, size = _pop(keys, cand, prov, size)
            if state[c] != PENDING:
                continue
            state[c] = IN_BATCH
            cy = c // nxg
            qy = q // nxg
            ddx = (c - cy * nxg - (q - qy * nxg)) * step_x
            ddy = (cy - qy) * step_y
            shift_warp(params[q], ddx, ddy, guesses[nbatch])
            batch[nbatch] = c
            nbatch += 1
        if nbatch == 0:
            break
        solve_points(
            ref, grad_x, grad_y, roi, coef, order, centres_x, centres_y, off_x, off_y,
            min_points, min_variance, shape_order, max_iterations, tolerance,
            min_correlation, batch[:nbatch], guesses[:nbatch], params, zncc, status,
            iterations, n_threads,
        )
        n_solved += nbatch
        for i in range(nbatch):
            c = batch[i]
            attempts[c] += 1
            if status[c] == OK:
                state[c] = SOLVED
            elif attempts[c] >= max_attempts:
                state[c] = FAILED
            else:
                state[c] = PENDING
        for i in range(nbatch):
            c = batch[i]
            if state[c] == SOLVED:
                size = _push_neighbours(c, nxg, nyg, state, zncc, keys, cand, prov, size)
    return n_solved
