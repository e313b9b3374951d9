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

from .icgn import OK, solve_points

__all__ = ["propagate"]

PENDING = 0
SOLVED = 1
IN_BATCH = 2
FAILED = 3
INVALID = -1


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
    guesses = np.empty((batch_size, 6))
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
            guesses[nbatch, 0] = params[q, 0] + params[q, 1] * ddx + params[q, 2] * ddy
            guesses[nbatch, 3] = params[q, 3] + params[q, 4] * ddx + params[q, 5] * ddy
            guesses[nbatch, 1] = params[q, 1]
            guesses[nbatch, 2] = params[q, 2]
            guesses[nbatch, 4] = params[q, 4]
            guesses[nbatch, 5] = params[q, 5]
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
