"""Compiled upkeep of the channel-edge terms when the channel mask changes.

:meth:`PorePressurePDE.set_channel_mask` runs once per camera frame. The terms it
derives from the mask and the edge fractions θ (eq:channeledge) are local: a cell's

* ``extra = Σ (1/θ_k − 1)/h_k²`` over its channel faces [1/m²] (what the fused sweeps
  of the exponential solver add), and
* ``excess = Σ (1/θ_k − 2)/h_k²`` (what a channel face adds to its Gershgorin row sum),

plus the inlet term ``(1/θ_x−[0, j] − 2)/dx²`` of the free cells of column 0, depend on
that cell's own mask value and on its four neighbours' only. When the mask changes
and θ does not, only the changed cells and their neighbours need recomputing: a
growing channel adds a few dozen cells per frame on the paper's grid, against
56 000 cells that a whole-grid pass touches. Both paths evaluate the same
per-cell expression, in the same order of the faces, so the incremental result is
bit-for-bit the one computed from scratch (``tests/pdes/test_mask_updates.py``).
"""

from __future__ import annotations

import numba as nb
import numpy as np

_JIT = dict(cache=True, nogil=True, boundscheck=False)


@nb.njit(**_JIT)
def _block_terms(mask, theta, i0, i1, j0, j1, hx2, hy2, extra, excess, largest):
    """Write ``extra`` and ``excess`` of the cells ``[i0, i1) × [j0, j1)``.

    The one place the terms are evaluated (a whole-grid rebuild is one block, an
    update one block per changed cell: a call per cell would cost more than the cell,
    for the reference counting of the arrays). Returns ``(largest written excess,
    lost)``: ``lost`` is True when a cell that held ``largest`` (> 0) now holds less,
    so the maximum over the grid must be taken again.
    """
    nx, ny = mask.shape
    best = 0.0
    lost = False
    for i in range(i0, i1):
        for j in range(j0, j1):
            e = 0.0
            g = 0.0
            if not mask[i, j]:
                # faces in the order x−, x+, y−, y+ (that of operators.DIRECTIONS),
                # so the sum rounds as a sum over the direction axis does
                if i > 0 and mask[i - 1, j]:
                    th = theta[0, i, j]
                    e += (1.0 / th - 1.0) / hx2
                    g += (1.0 / th - 2.0) / hx2
                if i < nx - 1 and mask[i + 1, j]:
                    th = theta[1, i, j]
                    e += (1.0 / th - 1.0) / hx2
                    g += (1.0 / th - 2.0) / hx2
                if j > 0 and mask[i, j - 1]:
                    th = theta[2, i, j]
                    e += (1.0 / th - 1.0) / hy2
                    g += (1.0 / th - 2.0) / hy2
                if j < ny - 1 and mask[i, j + 1]:
                    th = theta[3, i, j]
                    e += (1.0 / th - 1.0) / hy2
                    g += (1.0 / th - 2.0) / hy2
                if i == 0:
                    # the inlet face: p_in at θ instead of the ghost 2 p_in − P of
                    # the plain stencil (zero for θ = 1/2)
                    inlet = (1.0 / theta[0, 0, j] - 2.0) / hx2
                    e += inlet
                    g += inlet
            if largest > 0.0 and excess[i, j] == largest and g < largest:
                lost = True
            extra[i, j] = e
            excess[i, j] = g
            if g > best:
                best = g
    return best, lost


@nb.njit(**_JIT)
def _largest(a):
    """``max(0, a.max())``: the Gershgorin excess never lowers the bound."""
    best = 0.0
    nx, ny = a.shape
    for i in range(nx):
        for j in range(ny):
            if a[i, j] > best:
                best = a[i, j]
    return best


@nb.njit(**_JIT)
def rebuild_edge_terms(mask, theta, hx2, hy2, extra, excess):
    """Recompute ``extra`` and ``excess`` on every cell; return ``max(0, excess)``."""
    nx, ny = mask.shape
    best, _ = _block_terms(mask, theta, 0, nx, 0, ny, hx2, hy2, extra, excess, 0.0)
    return best


@nb.njit(**_JIT)
def update_edge_terms(live, new, theta, hx2, hy2, extra, excess, largest, changed):
    """Copy ``new`` into the live mask and update the terms around the changed cells.

    Parameters
    ----------
    live : numpy.ndarray of bool, shape (nx, ny)
        The mask the terms were computed for; overwritten with ``new``.
    new : numpy.ndarray of bool, shape (nx, ny)
        The next mask.
    theta : numpy.ndarray, shape (4, nx, ny)
        Edge fractions [spacings], the same as for the last update.
    hx2, hy2 : float
        Squared spacings [m²].
    extra, excess : numpy.ndarray, shape (nx, ny)
        Terms [1/m²] of ``live``, updated in place.
    largest : float
        ``max(0, excess.max())`` [1/m²] before the update.
    changed : numpy.ndarray of int64, size ≥ nx·ny
        Scratch space for the flat indices of the changed cells.

    Returns
    -------
    n_changed : int
        Cells whose mask value changed.
    largest : float
        ``max(0, excess.max())`` [1/m²] after the update.
    """
    nx, ny = live.shape
    n = 0
    for i in range(nx):
        # a branch-free test per row first: most rows do not change
        diff = False
        for j in range(ny):
            diff |= live[i, j] != new[i, j]
        if not diff:
            continue
        for j in range(ny):
            if live[i, j] != new[i, j]:
                live[i, j] = new[i, j]
                changed[n] = i * ny + j
                n += 1
    best = largest
    lost = False
    for k in range(n):
        i, j = divmod(changed[k], ny)
        # the cell itself and the neighbours whose channel faces it adds or removes
        # (the 3 × 3 block around it: the corners cost less than a second call)
        b, gone = _block_terms(live, theta, max(i - 1, 0), min(i + 2, nx), max(j - 1, 0),
                               min(j + 2, ny), hx2, hy2, extra, excess, largest)
        best = max(best, b)
        lost = lost or gone
    if lost:
        best = _largest(excess)
    return n, best


@nb.njit(**_JIT)
def fractions_valid(theta):
    """Whether every θ is finite and in (0, 1] (the rule of ``check_edge_fractions``)."""
    for v in theta.ravel():
        if not (v > 0.0 and v <= 1.0):  # also False for NaN
            return False
    return True


@nb.njit(**_JIT)
def load_fractions(src, dst, theta_min):
    """``dst ← max(src, θ_min)``, the inlet entries ``dst[0, 0]`` at most 1/2.

    The same values as :func:`pde_granular.operators.check_edge_fractions` of a valid
    array, written into the live buffer without temporaries.
    """
    _, nx, ny = src.shape
    for k in range(4):
        for i in range(nx):
            for j in range(ny):
                v = src[k, i, j]
                dst[k, i, j] = v if v >= theta_min else theta_min
    for j in range(ny):
        if dst[0, 0, j] > 0.5:
            dst[0, 0, j] = 0.5


@nb.njit(**_JIT)
def hold(data, mask, value):
    """``data[mask] = value`` without the temporaries of boolean indexing."""
    nx, ny = mask.shape
    for i in range(nx):
        for j in range(ny):
            if mask[i, j]:
                data[i, j] = value
