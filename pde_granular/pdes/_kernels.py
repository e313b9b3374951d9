"""Compiled stencils of the pore-pressure equation (eq:airevolution, eq:presseq).

The state ``P`` is the overpressure ``p = P_abs − P0`` [Pa]. Which pressure each term
uses follows from eq:densityeq with the ideal-gas density ``ρ_f ∝ P_abs``:

* diffusion, ``(1/φ) ∇·(K ∇p)`` with the conductance ``K = φ D = κ P0/μ`` [m²/s]:
  eq:densityeq has ``1/φ`` outside the divergence, so the face conductances are built
  from ``φ D`` and the sum of face fluxes is divided by the cell's own φ. The ideal-gas
  form multiplies ``K`` by ``P_abs/P0`` on each face; the linear form (eq:airevolution)
  replaces ``P_abs`` by ``P0`` there. With a uniform φ this is exactly ``∇·(D∇p)``;
* advection, ``−v·∇p``: only the gradient enters, and ``∇P_abs = ∇p``;
* compaction, ``−(P_abs/φ) ∇·v = −((p + P0)/φ) ∇·v``: the source is proportional to the
  gas density, i.e. to the absolute pressure, and not linearised (eq:airevolution
  keeps the P of eq:presseq there).

Each factory returns a numba function ``kernel(P, out)`` that *adds* or *writes* one
group of terms for every free cell. Live quantities (channel mask, diffusivity,
porosity, velocity) are reached through array constructors built from the buffers'
addresses, so the compiled code reads whatever the buffers hold at call time: numba
would otherwise freeze arrays below about 1 MB into the machine code as constants.

Boundary handling, shared by all kernels: the outer x faces carry Dirichlet values
(ghost = 2·face − P), the y faces are sealed (ghost = P), and a neighbour inside the
channel mask is replaced by the ghost ``P + (p_in − P)/θ`` that puts ``p_in`` on the
channel edge, at the distance ``θ`` (in spacings, from the live ``edge_fractions``
buffer of shape (4, nx, ny), directions x−, x+, y−, y+) from the cell centre
(eq:channeledge in :mod:`pde_granular.operators`; θ = 1/2 is the shared face, the
ghost ``2 p_in − P`` of the x faces). The inlet face x = 0 reads the same buffer: the
x− entry of a column-0 cell is the distance to the inlet's ``p_in`` (1/2, the face,
unless a channel thinner than half a cell lines the inlet there). Whatever the state
holds inside the mask is never read.
"""

from __future__ import annotations

import numba as nb
import numpy as np
from pde.backends.numba.utils import make_array_constructor

from ..solvers import threads

__all__ = [
    "make_uniform_diffusion_kernel",
    "make_flux_diffusion_kernel",
    "make_advection_compaction_kernel",
    "make_mask_enforcer",
]

# below this many cells thread start-up costs more than the stencil itself
_PARALLEL_MIN_CELLS = 20_000


def _keep(kernel, *buffers):
    """Attach the live buffers to the compiled kernel that reads them by address.

    The kernel holds only the buffers' addresses; without a reference a kernel that
    outlives its PDE would read freed memory.
    """
    kernel.live_buffers = buffers
    return kernel


def _jit(n_cells: int):
    """Compile a ``kernel(P, out)``: serial on small grids, else with a thread budget.

    On grids of at least ``_PARALLEL_MIN_CELLS`` cells the loop is compiled parallel
    and wrapped so that each call runs on ``threads.thread_budget[0]`` threads (read
    by address, so a solver can change it between calls). The budget is set here, at
    build time, from the cores that are free (:func:`threads.choose_threads`): a
    py-pde solver that calls the rate from its own compiled loop keeps that choice for
    the run, while the exponential solver refreshes it every frame.
    """
    if n_cells < _PARALLEL_MIN_CELLS:
        return nb.njit(parallel=False, fastmath=False, cache=False)
    threads.update_budget(n_cells, min_work=_PARALLEL_MIN_CELLS)

    def decorate(func):
        return _budgeted(nb.njit(parallel=True, fastmath=False, cache=False)(func))

    return decorate


def _budgeted(body):
    """``body(P, out)`` on the live thread budget (at most the caller's numba count)."""
    get_budget = make_array_constructor(threads.thread_budget)

    @nb.njit
    def kernel(P: np.ndarray, out: np.ndarray) -> None:
        before = nb.get_num_threads()
        # a caller that lowered numba's count (numba.set_num_threads) keeps its limit
        nb.set_num_threads(min(before, get_budget()[0]))
        body(P, out)
        nb.set_num_threads(before)

    return kernel


def make_uniform_diffusion_kernel(
    shape, spacings, p_in: float, p_out: float, mask: np.ndarray, diffusivity: np.ndarray,
    edge_fractions: np.ndarray,
):
    """``out = D ∇²P`` [Pa/s] with a uniform diffusivity D [m²/s] (1-element buffer).

    The linearised diffusion of eq:airevolution (``P_abs ≈ P0`` inside the divergence);
    with a uniform φ the ``1/φ`` of eq:densityeq cancels against the ``φ`` in
    ``K = φ D``, so no porosity is read.
    """
    nx, ny = shape
    dx, dy = spacings
    idx2, idy2 = 1.0 / dx**2, 1.0 / dy**2
    get_mask = make_array_constructor(mask)
    get_d = make_array_constructor(diffusivity)
    get_theta = make_array_constructor(edge_fractions)

    @_jit(nx * ny)
    def kernel(P: np.ndarray, out: np.ndarray) -> None:
        m = get_mask()
        d = get_d()[0]
        th = get_theta()
        for i in nb.prange(nx):
            for j in range(ny):
                if m[i, j]:
                    out[i, j] = 0.0
                    continue
                c = P[i, j]
                if i == 0:
                    left = c + (p_in - c) / th[0, i, j]
                elif m[i - 1, j]:
                    left = c + (p_in - c) / th[0, i, j]
                else:
                    left = P[i - 1, j]
                if i == nx - 1:
                    right = 2.0 * p_out - c
                elif m[i + 1, j]:
                    right = c + (p_in - c) / th[1, i, j]
                else:
                    right = P[i + 1, j]
                if j == 0:
                    down = c
                elif m[i, j - 1]:
                    down = c + (p_in - c) / th[2, i, j]
                else:
                    down = P[i, j - 1]
                if j == ny - 1:
                    up = c
                elif m[i, j + 1]:
                    up = c + (p_in - c) / th[3, i, j]
                else:
                    up = P[i, j + 1]
                out[i, j] = d * ((left - 2.0 * c + right) * idx2 + (down - 2.0 * c + up) * idy2)

    return _keep(kernel, mask, diffusivity, edge_fractions)


def make_flux_diffusion_kernel(
    shape,
    spacings,
    p_in: float,
    p_out: float,
    mask: np.ndarray,
    diffusivity_field: np.ndarray,
    porosity_field: np.ndarray,
    edge_fractions: np.ndarray,
    *,
    nonlinear: bool,
    p0: float,
):
    """``out = (1/φ) ∇·(K ∇P)`` in flux form, ``K = φ D`` on the faces [Pa/s].

    Parameters
    ----------
    shape, spacings : tuple
        Grid ``(nx, ny)`` and spacings ``(dx, dy)`` [m].
    p_in, p_out : float
        Overpressures [Pa] on the inlet face (and in the channel) and on the outlet face.
    mask : numpy.ndarray of bool, shape (nx, ny)
        Live channel mask.
    diffusivity_field, porosity_field : numpy.ndarray, shape (nx, ny)
        Live buffers of D [m²/s] and φ [-] per cell.
    nonlinear : bool
        Multiply each face conductance by ``P_abs/P0 = 1 + P_face/P0`` (eq:presseq),
        ``P_face`` the arithmetic mean of the face's two overpressures.
    p0 : float
        Absolute reference pressure P0 [Pa].

    Notes
    -----
    eq:densityeq reads ``∂ρ_f/∂t = (1/(φμ)) ∇·(κ ρ_f ∇P) …``: the conserved flux is
    ``(κ/μ) ρ_f ∇P``, so the face value is the harmonic mean (series conductance of the
    two half cells) of ``K = κ P0/μ = φ D``, not of D, and ``1/φ`` of the cell is
    applied after the divergence. A Dirichlet face uses the cell's own K over half a
    cell (the inlet over its ``θ``), the channel edge the cell's own K over ``θ`` cells
    (eq:channeledge), with
    ``P_abs`` of the mean of the edge value and the cell's (exact for a conductance
    linear in P over that distance); the K stored in channel cells is never read.
    """
    nx, ny = shape
    dx, dy = spacings
    idx2, idy2 = 1.0 / dx**2, 1.0 / dy**2
    get_mask = make_array_constructor(mask)
    get_d = make_array_constructor(diffusivity_field)
    get_phi = make_array_constructor(porosity_field)
    get_theta = make_array_constructor(edge_fractions)
    inv_p0 = 1.0 / p0

    @nb.njit(inline="always")
    def face(k1, k2, p1, p2):
        k = 2.0 * k1 * k2 / (k1 + k2) if k1 + k2 > 0 else 0.0
        if nonlinear:
            k *= 1.0 + 0.5 * (p1 + p2) * inv_p0
        return k

    @_jit(nx * ny)
    def kernel(P: np.ndarray, out: np.ndarray) -> None:
        m = get_mask()
        dfield = get_d()
        phi = get_phi()
        th = get_theta()
        for i in nb.prange(nx):
            for j in range(ny):
                if m[i, j]:
                    out[i, j] = 0.0
                    continue
                c = P[i, j]
                kc = phi[i, j] * dfield[i, j]
                # x- face: the inlet face carries p_in with the cell's own K
                if i == 0:
                    fl = face(kc, kc, p_in, p_in) * (p_in - c) / th[0, i, j]
                elif m[i - 1, j]:
                    fl = face(kc, kc, p_in, c) * (p_in - c) / th[0, i, j]
                else:
                    pl = P[i - 1, j]
                    fl = face(phi[i - 1, j] * dfield[i - 1, j], kc, pl, c) * (pl - c)
                if i == nx - 1:
                    fr = face(kc, kc, p_out, p_out) * 2.0 * (p_out - c)
                elif m[i + 1, j]:
                    fr = face(kc, kc, p_in, c) * (p_in - c) / th[1, i, j]
                else:
                    pr = P[i + 1, j]
                    fr = face(phi[i + 1, j] * dfield[i + 1, j], kc, pr, c) * (pr - c)
                fd = 0.0
                if j > 0:
                    if m[i, j - 1]:
                        fd = face(kc, kc, p_in, c) * (p_in - c) / th[2, i, j]
                    else:
                        pd = P[i, j - 1]
                        fd = face(phi[i, j - 1] * dfield[i, j - 1], kc, pd, c) * (pd - c)
                fu = 0.0
                if j < ny - 1:
                    if m[i, j + 1]:
                        fu = face(kc, kc, p_in, c) * (p_in - c) / th[3, i, j]
                    else:
                        pu = P[i, j + 1]
                        fu = face(phi[i, j + 1] * dfield[i, j + 1], kc, pu, c) * (pu - c)
                out[i, j] = ((fl + fr) * idx2 + (fd + fu) * idy2) / phi[i, j]

    return _keep(kernel, mask, diffusivity_field, porosity_field, edge_fractions)


def make_advection_compaction_kernel(
    shape,
    spacings,
    p_in: float,
    p_out: float,
    mask: np.ndarray,
    velocity: np.ndarray,
    divergence: np.ndarray,
    porosity_field: np.ndarray,
    edge_fractions: np.ndarray,
    *,
    advection: bool,
    compaction: bool,
    p0: float,
):
    """``out += −v·∇P − ((P + P0)/φ) ∇·v`` for the granular velocity ``v`` [m/s].

    Parameters
    ----------
    velocity : numpy.ndarray, shape (2, nx, ny)
        Live buffer of the granular velocity [m/s].
    divergence : numpy.ndarray, shape (nx, ny)
        Live buffer of ``∇·v`` [1/s], filled when the velocity is set.
    porosity_field : numpy.ndarray, shape (nx, ny)
        Live buffer of φ per cell.
    p0 : float
        Absolute reference pressure P0 [Pa]; the compaction source carries the
        absolute pressure ``P + P0`` (eq:densityeq with ``ρ_f ∝ P_abs``).

    Notes
    -----
    Advection uses first-order upwinding, which keeps the scheme monotone at any cell
    Péclet number and is first-order accurate in Δx. An upstream channel cell gives
    the edge ghost ``P + (p_in − P)/θ``: the difference quotient over the distance to
    the edge. The compaction term is affine in
    P: ``−(P/φ)∇·v`` couples to the state, ``−(P0/φ)∇·v`` is a constant forcing that
    raises the pressure of compacting beads (∇·v < 0) even where ``P = 0``.
    """
    nx, ny = shape
    dx, dy = spacings
    get_mask = make_array_constructor(mask)
    get_v = make_array_constructor(velocity)
    get_div = make_array_constructor(divergence)
    get_phi = make_array_constructor(porosity_field)
    get_theta = make_array_constructor(edge_fractions)

    @_jit(nx * ny)
    def kernel(P: np.ndarray, out: np.ndarray) -> None:
        m = get_mask()
        v = get_v()
        div = get_div()
        phi = get_phi()
        th = get_theta()
        for i in nb.prange(nx):
            for j in range(ny):
                if m[i, j]:
                    continue
                c = P[i, j]
                acc = 0.0
                if advection:
                    vx = v[0, i, j]
                    vy = v[1, i, j]
                    if vx > 0:
                        if i == 0:
                            up = c + (p_in - c) / th[0, i, j]
                        else:
                            up = c + (p_in - c) / th[0, i, j] if m[i - 1, j] else P[i - 1, j]
                        acc -= vx * (c - up) / dx
                    elif vx < 0:
                        if i == nx - 1:
                            up = 2.0 * p_out - c
                        else:
                            up = c + (p_in - c) / th[1, i, j] if m[i + 1, j] else P[i + 1, j]
                        acc -= vx * (up - c) / dx
                    if vy > 0 and j > 0:
                        up = c + (p_in - c) / th[2, i, j] if m[i, j - 1] else P[i, j - 1]
                        acc -= vy * (c - up) / dy
                    elif vy < 0 and j < ny - 1:
                        up = c + (p_in - c) / th[3, i, j] if m[i, j + 1] else P[i, j + 1]
                        acc -= vy * (up - c) / dy
                if compaction:
                    # absolute pressure: the gas mass in the pore volume is ∝ P + P0
                    acc -= (c + p0) / phi[i, j] * div[i, j]
                out[i, j] += acc

    return _keep(kernel, mask, velocity, divergence, porosity_field, edge_fractions)


def make_mask_enforcer(mask: np.ndarray, p_in: float):
    """Jitted ``enforce(P)`` setting ``P = p_in`` wherever the live mask is set."""
    get_mask = make_array_constructor(mask)

    @nb.njit
    def enforce(P: np.ndarray) -> None:
        m = get_mask()
        nx, ny = m.shape
        for i in range(nx):
            for j in range(ny):
                if m[i, j]:
                    P[i, j] = p_in

    return _keep(enforce, mask)
