"""Compiled stencils of the pore-pressure equation (eq:airevolution, eq:presseq).

Each factory returns a numba function ``kernel(P, out)`` that *adds* or *writes* one
group of terms for every free cell. Live quantities (channel mask, diffusivity,
porosity, velocity) are reached through array constructors built from the buffers'
addresses, so the compiled code reads whatever the buffers hold at call time: numba
would otherwise freeze arrays below about 1 MB into the machine code as constants.

Boundary handling, shared by all kernels: the outer x faces carry Dirichlet values
(ghost = 2·face − P), the y faces are sealed (ghost = P), and a neighbour inside the
channel mask contributes ``p_in`` whatever the state holds there.
"""

from __future__ import annotations

import numba as nb
import numpy as np
from pde.backends.numba.utils import make_array_constructor

__all__ = [
    "make_uniform_diffusion_kernel",
    "make_flux_diffusion_kernel",
    "make_advection_compaction_kernel",
    "make_mask_enforcer",
]

# below this many cells thread start-up costs more than the stencil itself
_PARALLEL_MIN_CELLS = 20_000


def _jit(n_cells: int):
    return nb.njit(parallel=n_cells >= _PARALLEL_MIN_CELLS, fastmath=False, cache=False)


def make_uniform_diffusion_kernel(
    shape, spacings, p_in: float, p_out: float, mask: np.ndarray, diffusivity: np.ndarray
):
    """``out = D ∇²P`` with a uniform diffusivity read from the 1-element buffer."""
    nx, ny = shape
    dx, dy = spacings
    idx2, idy2 = 1.0 / dx**2, 1.0 / dy**2
    get_mask = make_array_constructor(mask)
    get_d = make_array_constructor(diffusivity)

    @_jit(nx * ny)
    def kernel(P: np.ndarray, out: np.ndarray) -> None:
        m = get_mask()
        d = get_d()[0]
        for i in nb.prange(nx):
            for j in range(ny):
                if m[i, j]:
                    out[i, j] = 0.0
                    continue
                c = P[i, j]
                if i == 0:
                    left = 2.0 * p_in - c
                elif m[i - 1, j]:
                    left = p_in
                else:
                    left = P[i - 1, j]
                if i == nx - 1:
                    right = 2.0 * p_out - c
                elif m[i + 1, j]:
                    right = p_in
                else:
                    right = P[i + 1, j]
                if j == 0:
                    down = c
                elif m[i, j - 1]:
                    down = p_in
                else:
                    down = P[i, j - 1]
                if j == ny - 1:
                    up = c
                elif m[i, j + 1]:
                    up = p_in
                else:
                    up = P[i, j + 1]
                out[i, j] = d * ((left - 2.0 * c + right) * idx2 + (down - 2.0 * c + up) * idy2)

    return kernel


def make_flux_diffusion_kernel(
    shape,
    spacings,
    p_in: float,
    p_out: float,
    mask: np.ndarray,
    diffusivity_field: np.ndarray,
    *,
    nonlinear: bool,
    p0: float,
):
    """``out = ∇·(K ∇P)`` in flux form with face conductances.

    ``K = D`` for a spatially varying diffusivity (harmonic mean of the two cells on
    each face), times ``P_abs/P0`` on the face for the ideal-gas form eq:presseq
    (``P_abs = P + P0``, arithmetic mean of the face's two pressures).
    """
    nx, ny = shape
    dx, dy = spacings
    idx2, idy2 = 1.0 / dx**2, 1.0 / dy**2
    get_mask = make_array_constructor(mask)
    get_d = make_array_constructor(diffusivity_field)
    inv_p0 = 1.0 / p0

    @nb.njit(inline="always")
    def face(d1, d2, p1, p2):
        k = 2.0 * d1 * d2 / (d1 + d2) if d1 + d2 > 0 else 0.0
        if nonlinear:
            k *= 1.0 + 0.5 * (p1 + p2) * inv_p0
        return k

    @_jit(nx * ny)
    def kernel(P: np.ndarray, out: np.ndarray) -> None:
        m = get_mask()
        dfield = get_d()
        for i in nb.prange(nx):
            for j in range(ny):
                if m[i, j]:
                    out[i, j] = 0.0
                    continue
                c = P[i, j]
                dc = dfield[i, j]
                # x- face: the inlet face carries p_in with the cell's own D
                if i == 0:
                    fl = face(dc, dc, p_in, p_in) * 2.0 * (p_in - c)
                else:
                    pl = p_in if m[i - 1, j] else P[i - 1, j]
                    fl = face(dfield[i - 1, j], dc, pl, c) * (pl - c)
                if i == nx - 1:
                    fr = face(dc, dc, p_out, p_out) * 2.0 * (p_out - c)
                else:
                    pr = p_in if m[i + 1, j] else P[i + 1, j]
                    fr = face(dfield[i + 1, j], dc, pr, c) * (pr - c)
                fd = 0.0
                if j > 0:
                    pd = p_in if m[i, j - 1] else P[i, j - 1]
                    fd = face(dfield[i, j - 1], dc, pd, c) * (pd - c)
                fu = 0.0
                if j < ny - 1:
                    pu = p_in if m[i, j + 1] else P[i, j + 1]
                    fu = face(dfield[i, j + 1], dc, pu, c) * (pu - c)
                out[i, j] = (fl + fr) * idx2 + (fd + fu) * idy2

    return kernel


def make_advection_compaction_kernel(
    shape,
    spacings,
    p_in: float,
    p_out: float,
    mask: np.ndarray,
    velocity: np.ndarray,
    divergence: np.ndarray,
    porosity: np.ndarray,
    *,
    advection: bool,
    compaction: bool,
):
    """``out += −v·∇P − (P/φ) ∇·v`` for the granular velocity ``v`` [m/s].

    Advection uses first-order upwinding, which keeps the scheme monotone at any
    cell Péclet number; ``∇·v`` is read from a buffer filled when the velocity is set.
    """
    nx, ny = shape
    dx, dy = spacings
    get_mask = make_array_constructor(mask)
    get_v = make_array_constructor(velocity)
    get_div = make_array_constructor(divergence)
    get_phi = make_array_constructor(porosity)

    @_jit(nx * ny)
    def kernel(P: np.ndarray, out: np.ndarray) -> None:
        m = get_mask()
        v = get_v()
        div = get_div()
        inv_phi = 1.0 / get_phi()[0]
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
                            up = 2.0 * p_in - c
                        else:
                            up = p_in if m[i - 1, j] else P[i - 1, j]
                        acc -= vx * (c - up) / dx
                    elif vx < 0:
                        if i == nx - 1:
                            up = 2.0 * p_out - c
                        else:
                            up = p_in if m[i + 1, j] else P[i + 1, j]
                        acc -= vx * (up - c) / dx
                    if vy > 0 and j > 0:
                        up = p_in if m[i, j - 1] else P[i, j - 1]
                        acc -= vy * (c - up) / dy
                    elif vy < 0 and j < ny - 1:
                        up = p_in if m[i, j + 1] else P[i, j + 1]
                        acc -= vy * (up - c) / dy
                if compaction:
                    acc -= c * inv_phi * div[i, j]
                out[i, j] += acc

    return kernel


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

    return enforce
