"""An independent finite-volume reference of the pore-pressure equation, for tests.

Written from scratch with ``scipy.sparse`` and shared with nothing in
``pde_granular``: it assembles the semi-discrete system ``dp/dt = A p + b`` face by
face (the package's kernels loop over cells), and integrates it exactly in time with
``scipy.sparse.linalg.expm_multiply`` on the augmented system ``(p, 1)``.

Equation (eq:densityeq with ``ρ_f ∝ P_abs``, linearised in the diffusion term only, as
eq:airevolution), for the overpressure ``p = P_abs − P0`` [Pa]::

    dp/dt = (1/φ) ∇·(φ D ∇p) − v·∇p − ((p + P0)/φ) ∇·v

Discretisation: cell-centred grid of ``nx × ny`` cells; Dirichlet values on the x faces
(ghost ``2·p_face − p``: ``p_in`` at x = 0, ``p_out`` at x = L), sealed y faces; face
conductance the harmonic mean of ``φ D`` of the two cells (the cell's own on a
Dirichlet face); first-order upwind advection with the same ghosts; the compaction
source with the absolute pressure, ``∇·v`` given by the caller (so it can be the exact
divergence). Cells of the channel mask are unknowns with an empty row: they keep the
``p_in`` they start with and are not coupled to anything. A face between a free cell
and a channel cell is a Dirichlet boundary at the distance ``θ·h`` from the free
centre (θ = 1/2 unless given: the face itself): the free cell's own conductance over
that distance, ``k/(θ h)`` per unit area, and for advection the upstream difference
over that distance.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla


def _per_cell(value, shape):
    return np.broadcast_to(np.asarray(value, dtype=float), shape)


def assemble(nx, ny, dx, dy, *, p_in, p_out=0.0, diffusivity, porosity, mask=None,
             velocity=None, divergence=None, p0=1e5, absolute=True, theta=None):
    """Sparse ``(A, b)`` of the semi-discrete equation; ``b`` holds every constant.

    Parameters
    ----------
    nx, ny : int
        Cells along x (flow) and y.
    dx, dy : float
        Spacings [m].
    p_in, p_out : float
        Overpressure [Pa] on the faces x = 0 and x = L (and ``p_in`` in the channel).
    diffusivity, porosity : float or array_like (nx, ny)
        D [m²/s] and φ [-] per cell.
    mask : array_like of bool (nx, ny), optional
        Channel cells (rows left empty).
    velocity : array_like (2, nx, ny), optional
        Granular velocity [m/s] for the upwind advection ``−v·∇p``.
    divergence : array_like (nx, ny), optional
        ``∇·v`` [1/s] for the compaction source; none without it.
    p0 : float
        Atmospheric pressure P0 [Pa].
    absolute : bool
        Source ``−((p + P0)/φ)∇·v`` (True) or the overpressure-only ``−(p/φ)∇·v``.
    theta : callable, optional
        ``theta(i, j, di, dj)``: distance [spacings] from the centre of free cell
        (i, j) to the channel edge towards its channel neighbour (i + di, j + dj);
        1/2 by default. ``theta(0, j, -1, 0)`` is the distance to the inlet's
        ``p_in`` (at most 1/2, the face).
    """
    shape = (nx, ny)
    n = nx * ny
    d = _per_cell(diffusivity, shape)
    phi = _per_cell(porosity, shape)
    k = phi * d  # conductance κ P0 / μ [m²/s]
    mask = np.zeros(shape, bool) if mask is None else np.asarray(mask, bool)
    rows, cols, vals = [], [], []
    b = np.zeros(n)

    def idx(i, j):
        return i * ny + j

    def add(r, c, v):
        rows.append(r)
        cols.append(c)
        vals.append(v)

    def harmonic(a, c):
        return 2.0 * a * c / (a + c)

    def edge(i, j, di, dj):
        return 0.5 if theta is None else float(theta(i, j, di, dj))

    # interior faces normal to x and y: one flux, two cells
    for (di, dj, h) in ((1, 0, dx), (0, 1, dy)):
        for i in range(nx - di):
            for j in range(ny - dj):
                a, c = (i, j), (i + di, j + dj)
                if mask[a] and mask[c]:
                    continue
                if mask[a] or mask[c]:
                    # the channel edge on this segment: a Dirichlet value p_in
                    me, sign = (c, -1) if mask[a] else (a, 1)
                    kf = k[me] / (edge(*me, sign * di, sign * dj) * h**2) / phi[me]
                    add(idx(*me), idx(*me), -kf)
                    b[idx(*me)] += kf * p_in
                    continue
                kf = harmonic(k[a], k[c]) / h**2
                for me, other in ((a, c), (c, a)):
                    add(idx(*me), idx(*me), -kf / phi[me])
                    add(idx(*me), idx(*other), kf / phi[me])
    # Dirichlet faces: the face value is half a cell away (the inlet's may be closer:
    # theta(0, j, -1, 0), a channel lining the inlet)
    for j in range(ny):
        for i, p_face in ((0, p_in), (nx - 1, p_out)):
            if mask[i, j]:
                continue
            dist = min(edge(0, j, -1, 0), 0.5) if i == 0 else 0.5
            kf = k[i, j] / (dist * dx**2) / phi[i, j]
            add(idx(i, j), idx(i, j), -kf)
            b[idx(i, j)] += kf * p_face

    if velocity is not None:
        v = np.asarray(velocity, float)
        for i in range(nx):
            for j in range(ny):
                if mask[i, j]:
                    continue
                r = idx(i, j)
                vx, vy = v[0, i, j], v[1, i, j]
                # −v ∂p/∂n from the upstream side, for n = x and y
                for comp, (vel, h, n_dir, s_idx) in enumerate(((vx, dx, nx, i), (vy, dy, ny, j))):
                    if vel == 0.0:
                        continue
                    s = 1 if vel > 0 else -1
                    up = s_idx - s
                    up_cell = (up, j) if comp == 0 else (i, up)
                    if 0 <= up < n_dir and mask[up_cell]:
                        # the channel edge upstream, θ h away
                        rate = abs(vel) / (edge(i, j, *((-s, 0) if comp == 0 else (0, -s))) * h)
                        add(r, r, -rate)
                        b[r] += rate * p_in
                    elif 0 <= up < n_dir:
                        add(r, r, -abs(vel) / h)
                        add(r, idx(*up_cell), abs(vel) / h)
                    elif comp == 0:  # the upstream Dirichlet face, half a cell away
                        face = p_in if up < 0 else p_out
                        dist = min(edge(0, j, -1, 0), 0.5) if up < 0 else 0.5
                        b[r] += abs(vel) / (dist * h) * face
                        add(r, r, -abs(vel) / (dist * h))
                    # a sealed wall upstream contributes nothing

    if divergence is not None:
        div = _per_cell(divergence, shape)
        for i in range(nx):
            for j in range(ny):
                if mask[i, j]:
                    continue
                add(idx(i, j), idx(i, j), -div[i, j] / phi[i, j])
                if absolute:
                    b[idx(i, j)] -= p0 * div[i, j] / phi[i, j]

    a_mat = sp.csr_matrix((vals, (rows, cols)), shape=(n, n))
    return a_mat, b


def evolve(a_mat, b, p_start, t):
    """Exact solution of ``dp/dt = A p + b`` at time t [s] from ``p_start``."""
    n = a_mat.shape[0]
    aug = sp.bmat([[a_mat, sp.csr_matrix(b.reshape(-1, 1))], [sp.csr_matrix((1, n)), None]])
    start = np.append(np.ravel(p_start), 1.0)
    return spla.expm_multiply(aug.tocsr() * t, start)[:-1].reshape(np.shape(p_start))


def steady(a_mat, b, mask, p_in):
    """Steady state ``A p + b = 0`` on the free cells, ``p_in`` in the mask."""
    mask = np.asarray(mask, bool)
    free = np.flatnonzero(~mask.ravel())
    fixed = np.flatnonzero(mask.ravel())
    a_csr = a_mat.tocsr()
    rhs = -b[free] - a_csr[free][:, fixed] @ np.full(fixed.size, p_in)
    p = np.full(mask.size, float(p_in))
    p[free] = spla.spsolve(a_csr[free][:, free].tocsc(), rhs)
    return p.reshape(mask.shape)


def crank_nicolson(a_mat, b, p_start, t, steps, smooth=5e-5):
    """``dp/dt = A p + b`` to time t [s]: exact over ``smooth``, then Crank–Nicolson.

    A discontinuous start excites stiff modes that Crank–Nicolson does not damp
    (its factor tends to −1); integrating the first ``smooth`` seconds exactly
    (:func:`evolve`) leaves them at ``exp(−λ·smooth)``, after which the ``steps``
    equal Crank–Nicolson steps are second order. One sparse LU serves all steps.
    """
    n = a_mat.shape[0]
    p = evolve(a_mat, b, p_start, min(smooth, t)).ravel() if smooth > 0 else np.ravel(p_start)
    rest = t - min(smooth, t)
    if rest <= 0:
        return p.reshape(np.shape(p_start))
    dt = rest / steps
    eye = sp.identity(n, format="csc")
    a_csc = sp.csc_matrix(a_mat)
    lu = spla.splu((eye - 0.5 * dt * a_csc).tocsc())
    explicit = (eye + 0.5 * dt * a_csc).tocsr()
    for _ in range(steps):
        p = lu.solve(explicit @ p + dt * b)
    return p.reshape(np.shape(p_start))
