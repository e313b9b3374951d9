r"""The truth pressure of the virtual experiment: its own operator, its own integrator.

The truth must be independent of the analysis it checks, so nothing here uses the
project's PDE kernels or solvers. The full pore-pressure equation (eq:airevolution,
with the absolute pressure in the compaction source and the diffusion in flux form)

.. math::

    \partial_t p = \frac{1}{\phi}\nabla\cdot\left(\frac{\kappa(\phi) P_0}{\mu}\nabla p\right)
                   - \vec v_g\cdot\nabla p - \frac{p + P_0}{\phi}\nabla\cdot\vec v_g

is discretised on a cell-centred grid with a porosity *field* ``φ = 1 − ρ_s``: the
face conductance ``κ P0/μ = φ D(φ)`` (Carman–Kozeny, eq:diffconst) is the harmonic
mean of the two cells, ``1/φ`` stays outside the divergence, advection is first-order
upwind, and the compaction source uses the finite-volume ``∇·v_g`` of the bead flow.
Boundaries are those of the experiment: ``p_in`` on the inlet face ``x = 0`` and
inside the channel (cells held at ``p_in``), ``0`` on the outlet face ``x = L``, no
flux through the side walls. The result is the affine system ``dp/dt = A p + b`` on
the packing cells.

Each frame is integrated with Crank–Nicolson steps whose matrix ``I − (k/2) A`` is
factorised once (sparse LU, in a fill-reducing order of the whole grid that is
computed once per run). After a step change (the start, and every frame whose
channel grew) the first two steps are replaced by four backward-Euler half steps
(Rannacher start-up), which share that matrix and damp the ringing Crank–Nicolson
shows after a step change.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..material import ATMOSPHERIC_PRESSURE, diffusivity
from ..validation import check_bool_array, check_positive

__all__ = ["TruthPressure", "pressure_operator", "pressure_stencil"]

#: smallest porosity used for the conductance (random close packing leaves 0.36)
_MIN_POROSITY = 0.05


def _harmonic(a, b):
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where((a > 0) & (b > 0), 2.0 * a * b / (a + b), 0.0)


def pressure_stencil(channel_mask, porosity, spacing, p_in: float, *, p_out: float = 0.0,
                     velocity=None, divergence=None, compaction_conductance=None,
                     p0: float = ATMOSPHERIC_PRESSURE):
    """``dp/dt = A p + b`` of :func:`pressure_operator` as 5-point coefficient arrays.

    Parameters are those of :func:`pressure_operator`.

    Returns
    -------
    diag, west, east, south, north : numpy.ndarray, shape (nx, ny)
        ``A`` of each packing cell: its diagonal and its couplings to the x−, x+, y−
        and y+ neighbour [1/s]; 0 in the channel, at the walls and towards channel
        cells (their fixed ``p_in`` is in ``b``).
    b : numpy.ndarray, shape (nx, ny)
        [Pa/s], 0 in the channel.
    free : numpy.ndarray of bool, shape (nx, ny)
        The packing cells (the unknowns).
    """
    mask = np.asarray(channel_mask, dtype=bool)
    if mask.ndim != 2:
        raise ValueError(f"`channel_mask` must be 2-D [x, y], got shape {mask.shape}")
    nx, ny = mask.shape
    if np.ndim(spacing) == 0:
        dx = dy = check_positive("spacing", spacing)
    else:
        dx, dy = (check_positive("spacing", s) for s in spacing)
    phi = np.clip(np.broadcast_to(np.asarray(porosity, dtype=float), mask.shape),
                  _MIN_POROSITY, 0.999)
    # κ P0 / μ = φ D(φ) [m²/s]: the conductance inside the divergence (eq:diffconst)
    cond = phi * diffusivity(phi, p0=p0)
    if compaction_conductance is not None:
        extra = np.nan_to_num(np.broadcast_to(np.asarray(compaction_conductance, float), mask.shape))
        if np.any(extra < 0):
            raise ValueError("`compaction_conductance` must be non-negative [m²/s]")
        cond = cond + extra
    free = ~mask
    diag = np.zeros(mask.shape)
    rhs = np.zeros(mask.shape)
    west, east, south, north = (np.zeros(mask.shape) for _ in range(4))

    def couple(off, sa, sb, coef):
        # coef (p_b − p_a) acting on cell a, for the pairs selected by sa, sb
        fa, fb = free[sa], free[sb]
        off[sa] += np.where(fa & fb, coef, 0.0)
        diag[sa] -= np.where(fa, coef, 0.0)
        # a channel neighbour is a fixed p_in
        rhs[sa] += np.where(fa & ~fb, coef * p_in, 0.0)

    inv_phi = 1.0 / phi
    # diffusion through interior faces
    kx = _harmonic(cond[:-1], cond[1:]) / (dx * dx)
    ky = _harmonic(cond[:, :-1], cond[:, 1:]) / (dy * dy)
    lo_x, hi_x = (slice(0, -1), slice(None)), (slice(1, None), slice(None))
    lo_y, hi_y = (slice(None), slice(0, -1)), (slice(None), slice(1, None))
    couple(east, lo_x, hi_x, kx * inv_phi[lo_x])
    couple(west, hi_x, lo_x, kx * inv_phi[hi_x])
    couple(north, lo_y, hi_y, ky * inv_phi[lo_y])
    couple(south, hi_y, lo_y, ky * inv_phi[hi_y])
    # inlet and outlet faces, half a cell from the centre
    k_in = 2.0 * cond[0] / (dx * dx) * inv_phi[0]
    k_out = 2.0 * cond[-1] / (dx * dx) * inv_phi[-1]
    diag[0] -= k_in
    rhs[0] += k_in * p_in
    diag[-1] -= k_out
    rhs[-1] += k_out * p_out

    if velocity is not None:
        v = np.nan_to_num(np.asarray(velocity, dtype=float))
        if v.shape != (2, nx, ny):
            raise ValueError(f"`velocity` must have shape {(2, nx, ny)}, got {v.shape}")
        vx, vy = v[0] * free, v[1] * free
        # −v·∇p, upwind: v_x > 0 takes the difference to the x− neighbour
        ax_pos = np.clip(vx, 0, None) / dx
        ax_neg = np.clip(-vx, 0, None) / dx
        ay_pos = np.clip(vy, 0, None) / dy
        ay_neg = np.clip(-vy, 0, None) / dy
        couple(west, hi_x, lo_x, ax_pos[hi_x])
        couple(east, lo_x, hi_x, ax_neg[lo_x])
        couple(south, hi_y, lo_y, ay_pos[hi_y])
        couple(north, lo_y, hi_y, ay_neg[lo_y])
        # the inlet and outlet faces hold p_in and p_out half a cell away
        diag[0] -= 2.0 * ax_pos[0]
        rhs[0] += 2.0 * ax_pos[0] * p_in
        diag[-1] -= 2.0 * ax_neg[-1]
        rhs[-1] += 2.0 * ax_neg[-1] * p_out
        # side walls: zero normal gradient, no advective contribution
    if divergence is not None:
        div = np.nan_to_num(np.broadcast_to(np.asarray(divergence, dtype=float), mask.shape)) * free
        # −(p + P0) ∇·v / φ: linear part and the P0 constant
        diag -= div * inv_phi
        rhs -= p0 * div * inv_phi
    diag[mask] = 0.0
    rhs[mask] = 0.0
    return diag, west, east, south, north, rhs, free


def pressure_operator(channel_mask, porosity, spacing, p_in: float, *, p_out: float = 0.0,
                      velocity=None, divergence=None, compaction_conductance=None,
                      p0: float = ATMOSPHERIC_PRESSURE):
    """Sparse ``A`` and ``b`` of ``dp/dt = A p + b`` on the packing cells.

    Parameters
    ----------
    channel_mask : array_like of bool, shape (nx, ny)
        Cells held at ``p_in``.
    porosity : float or array_like, shape (nx, ny)
        Porosity ``φ`` of each cell (channel values are not used).
    spacing : float or (float, float)
        Grid spacing [m].
    p_in, p_out : float
        Inlet and outlet overpressure [Pa].
    velocity : array_like, shape (2, nx, ny), optional
        Cell-centred bead velocity [m/s] (upwind advection); None for none.
    divergence : array_like, shape (nx, ny), optional
        ``∇·v_g`` [s⁻¹] (compaction source with the absolute pressure), explicit.
    compaction_conductance : array_like, shape (nx, ny), optional
        ``α_eff (p + P0)`` [m²/s]: the compaction source of a Bingham flow
        ``v_g = −α_eff ∇p`` written implicitly. Then
        ``−(p + P0)/φ ∇·v_g ≈ (1/φ) ∇·(α_eff (p + P0) ∇p)`` (dropping
        ``α_eff |∇p|²/φ``) adds to the conductance. Lagged explicitly, this feedback
        acts like a diffusivity ``α_eff (p + P0)/φ`` of order 1 m²/s and is unstable
        at 1 ms frames on a 2.5 mm grid; implicit it is unconditionally stable.
    p0 : float
        Absolute reference pressure ``P0`` [Pa].

    Returns
    -------
    A : scipy.sparse.csr_matrix, (n, n)
        n = number of packing cells, in C order of the grid.
    b : numpy.ndarray, (n,)
        [Pa/s].
    index : numpy.ndarray of int, shape (nx, ny)
        Unknown number of each packing cell, −1 in the channel.
    """
    diag, west, east, south, north, rhs, free = pressure_stencil(
        channel_mask, porosity, spacing, p_in, p_out=p_out, velocity=velocity,
        divergence=divergence, compaction_conductance=compaction_conductance, p0=p0)
    index = -np.ones(free.shape, dtype=np.int64)
    index[free] = np.arange(int(free.sum()))
    return _assemble(diag, (west, east, south, north), index), rhs[free], index


def _assemble(diag, couplings, index) -> sp.csr_matrix:
    """The CSR matrix of a 5-point stencil on the cells with ``index >= 0``."""
    free = index >= 0
    n = int(free.sum())
    rows, cols, vals = [index[free]], [index[free]], [diag[free]]
    west, east, south, north = couplings
    for off, sa, sb in ((west, np.s_[1:, :], np.s_[:-1, :]), (east, np.s_[:-1, :], np.s_[1:, :]),
                        (south, np.s_[:, 1:], np.s_[:, :-1]), (north, np.s_[:, :-1], np.s_[:, 1:])):
        c = off[sa]
        keep = c != 0
        rows.append(index[sa][keep])
        cols.append(index[sb][keep])
        vals.append(c[keep])
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                         shape=(n, n))


class TruthPressure:
    """Frame-by-frame Crank–Nicolson integration of the truth pressure.

    Parameters
    ----------
    shape : (int, int)
        Grid shape ``(nx, ny)``.
    spacing : float or (float, float)
        Grid spacing [m].
    p_in, p_out : float
        Inlet and outlet overpressure [Pa].
    substeps : int
        Steps per frame (the first two as four backward-Euler half steps, the rest
        Crank–Nicolson).
    p0 : float
        Absolute reference pressure [Pa].
    """

    def __init__(self, shape, spacing, p_in: float, *, p_out: float = 0.0,
                 substeps: int = 4, p0: float = ATMOSPHERIC_PRESSURE):
        self.shape = tuple(int(s) for s in shape)
        self.spacing = spacing
        self.p_in = check_positive("p_in", p_in)
        self.p_out = float(p_out)
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f"`substeps` must be a positive integer, got {substeps!r}")
        self.substeps = int(substeps)
        self.p0 = float(p0)
        self.pressure = np.zeros(self.shape)
        self.mask = np.zeros(self.shape, dtype=bool)
        self.factorisations = 0
        self.solves = 0
        # the start (p_in against 0 at the inlet face) is a step change
        self._stepped = True
        #: grid cells (flat C-order index) in the elimination order of the whole grid
        self._order = None

    def set_channel_mask(self, mask) -> None:
        """Replace the channel and hold ``p_in`` inside it."""
        mask = check_bool_array("mask", mask, self.shape)
        self._stepped |= bool(np.any(mask != self.mask))
        self.mask = mask.copy()
        self.pressure[self.mask] = self.p_in

    def _elimination_order(self) -> np.ndarray:
        # A fill-reducing ordering of the whole grid, computed once: the channel only
        # removes cells, and eliminating a subgraph in the induced order fills no
        # more than the whole graph did, so the ordering stays good as the channel
        # grows and the frames skip SuperLU's ordering step.
        if self._order is None:
            # the grid's 5-point graph (a Laplacian), whatever the first frame's channel
            index = np.arange(int(np.prod(self.shape))).reshape(self.shape)
            ones = np.ones(self.shape)
            walls = [ones.copy() for _ in range(4)]
            walls[0][0] = walls[1][-1] = walls[2][:, 0] = walls[3][:, -1] = 0.0
            graph = _assemble(4.0 + ones, [-w for w in walls], index).tocsc()
            perm_c = spla.splu(graph, permc_spec="MMD_AT_PLUS_A").perm_c
            self._order = np.argsort(perm_c)
        return self._order

    def advance(self, interval: float, porosity, *, velocity=None, divergence=None,
                compaction_conductance=None) -> np.ndarray:
        """Advance the pressure by ``interval`` [s] with the frame's fields frozen.

        Parameters
        ----------
        interval : float
            Frame time [s].
        porosity : float or array_like
            Porosity field ``φ`` of the frame.
        velocity, divergence : array_like, optional
            Bead velocity [m/s] and ``∇·v_g`` [s⁻¹] of the frame.
        compaction_conductance : array_like, optional
            Implicit compaction source of a Bingham flow, see :func:`pressure_operator`.

        Returns
        -------
        numpy.ndarray
            The pressure [Pa] at the end of the frame (the live array).
        """
        interval = check_positive("interval", interval)
        diag, *couplings, b, free = pressure_stencil(
            self.mask, porosity, self.spacing, self.p_in, p_out=self.p_out,
            velocity=velocity, divergence=divergence,
            compaction_conductance=compaction_conductance, p0=self.p0)
        order = self._elimination_order()
        # the packing cells numbered in that order: the matrix is factorised as built
        cells = order[free.ravel()[order]]
        index = -np.ones(free.size, dtype=np.int64)
        index[cells] = np.arange(cells.size)
        index = index.reshape(self.shape)
        a = _assemble(diag, couplings, index)
        b = b.ravel()[cells]
        p = self.pressure.ravel()[cells]
        k = interval / self.substeps
        n = a.shape[0]
        eye = sp.identity(n, format="csc")
        # relax=1, panel_size=8: SuperLU's supernode relaxation and panel width tuned on
        # the paper-scale matrix (1.19-1.24 x faster factorisation than its defaults,
        # measured interleaved); the factors are the same up to round-off
        lu = spla.splu((eye - 0.5 * k * a).tocsc(), permc_spec="NATURAL", relax=1, panel_size=8)
        self.factorisations += 1
        # Rannacher start-up: the first two steps as four backward-Euler half steps
        # with the same matrix (L-stable: they damp the stiff modes a new channel
        # excites, which Crank–Nicolson alone would carry on as ringing)
        start = min(2, self.substeps) if self._stepped else 0
        self._stepped = False
        for _ in range(2 * start):
            p = lu.solve(p + 0.5 * k * b)
        explicit = (eye + 0.5 * k * a).tocsr()
        for _ in range(self.substeps - start):
            p = lu.solve(explicit @ p + k * b)
        self.solves += 2 * start + self.substeps - start
        flat = self.pressure.reshape(-1)
        flat[cells] = p
        self.pressure[~free] = self.p_in
        return self.pressure
