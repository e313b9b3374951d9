r"""Compressibility of the packing below random close packing: compaction spreads.

A loose packing (``ρ_s ≈ 0.44``) pushed by the mobilised beads behind it does not
jump to random close packing in one bead layer: the granular stress that an excess of
beads raises rearranges the beads ahead of it, so the excess spreads into the packing
and the compaction is distributed over a zone (the paper's velocity falls roughly
linearly over the first 20 cm ahead of the channel; its ``∇·v`` peaks near
2.5 s⁻¹ at the 14 mm DIC scale). The closure used here is a diffusion of the excess
solid fraction ``e = (ρ_s − ρ_loose)₊``,

.. math::

    \partial_t \rho_s = \nabla\cdot\left(D_c \nabla e\right),

with a constant compaction diffusivity ``D_c`` [m²/s] (``α_g ρ_s ∂Π/∂ρ_s`` of a
granular pressure ``Π`` linear in the excess) and no flux through the walls, the outlet
mesh and the channel. The stress travels through the contact network: a cell thinned
below ``ρ_loose`` (behind the front, near the inlet) has lost its contacts and its
faces are closed to the spreading, so the spreading does not refill the dilated
packing that the Bingham flow leaves behind. It is prescribed, not emergent: ``D_c`` is a property of the
packing given to the forward model, and the analysis never reads it. With a constant
``D_c`` the compaction front advances as ``√(D_c t)``: fast near the inlet and slower
towards the outlet, like the paper's fronts (8–10 m/s over the first 25 cm, 1.5–3 m/s
after).

Each frame takes one backward-Euler step, split into an x sweep and a y sweep
(tridiagonal solves along each grid line, the order alternating between frames): the
step is unconditionally stable at any ``D_c Δt/Δx²``, costs O(cells), and each sweep
conserves the bead mass along its lines to round-off. The face fluxes are returned,
so that the bead velocity and ``∇·v`` of the frame include the rearrangement.

Layout: fields are ``[x, y]`` arrays on the forward grid; SI units.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..validation import check_bool_array, check_positive

__all__ = ["compaction_fluxes"]


@njit(cache=True)
def _implicit_lines(values, open_faces, tau, out, work_c, work_d):
    # backward Euler of a 1-D diffusion along axis 0 of `values`, one Thomas solve per
    # line; `open_faces[i, j]` couples cells i and i + 1 of line j (0 closes the face,
    # so the segments between channel cells are independent systems)
    n, m = values.shape
    for j in range(m):
        # forward elimination of the tridiagonal (−τ o_{i−1}, 1 + τ(o_{i−1} + o_i), −τ o_i)
        prev = 0.0
        for i in range(n):
            right = tau * open_faces[i, j] if i < n - 1 else 0.0
            diag = 1.0 + prev + right
            if i > 0:
                denom = diag + prev * work_c[i - 1]
                work_c[i] = -right / denom
                work_d[i] = (values[i, j] + prev * work_d[i - 1]) / denom
            else:
                work_c[i] = -right / diag
                work_d[i] = values[i, j] / diag
            prev = right
        out[n - 1, j] = work_d[n - 1]
        for i in range(n - 2, -1, -1):
            out[i, j] = work_d[i] - work_c[i] * out[i + 1, j]


def _sweep(excess, open_faces, tau):
    out = np.empty_like(excess)
    n = excess.shape[0]
    _implicit_lines(excess, open_faces, tau, out, np.empty(n), np.empty(n))
    return out


def compaction_fluxes(solid_fraction, channel_mask, spacing, dt: float, *,
                      diffusivity: float, loose_fraction, x_first: bool = True):
    """Bead area [m²] that one frame of compaction spreading moves across each face.

    One split backward-Euler step of ``∂ρ_s/∂t = ∇·(D_c ∇(ρ_s − ρ_loose)₊)`` (see the
    module docstring).

    Parameters
    ----------
    solid_fraction : array_like, shape (nx, ny)
        Solid fraction before the step (0 in the channel).
    channel_mask : array_like of bool, shape (nx, ny)
        Channel cells: no beads and no flux through their faces.
    spacing : (float, float)
        Grid spacing ``(Δx, Δy)`` [m].
    dt : float
        Step [s].
    diffusivity : float
        Compaction diffusivity ``D_c`` [m²/s]; 0 gives no fluxes.
    loose_fraction : float or array_like, shape (nx, ny)
        ``ρ_loose``: the solid fraction below which the packing carries no granular
        stress (the poured packing's, cell by cell).
    x_first : bool
        Sweep order; alternate it between steps to keep the splitting symmetric.

    Returns
    -------
    fx, fy : numpy.ndarray
        Bead area across the x faces ``(nx − 1, ny)`` and y faces ``(nx, ny − 1)``,
        positive towards larger index; ``Σ ρ_s A`` is unchanged by them.
    """
    rho = np.asarray(solid_fraction, dtype=float)
    chan = check_bool_array("channel_mask", channel_mask, rho.shape)
    dx, dy = (check_positive("spacing", s) for s in spacing)
    dt = check_positive("dt", dt)
    diffusivity = check_positive("diffusivity", diffusivity, allow_zero=True)
    nx, ny = rho.shape
    fx = np.zeros((nx - 1, ny))
    fy = np.zeros((nx, ny - 1))
    excess = np.where(chan, 0.0, np.clip(rho - loose_fraction, 0.0, None))
    if diffusivity == 0.0 or not excess.any():
        return fx, fy
    # the stress travels through the contact network: a cell thinned below the loose
    # packing has lost its contacts and neither passes nor takes it (the beads reach
    # it by the Bingham transport only), so the spreading does not refill the
    # dilated packing behind the front
    network = ~chan & (rho >= loose_fraction)
    open_x = np.zeros((nx, ny))
    open_x[:-1] = network[:-1] & network[1:]
    open_y = np.zeros((ny, nx))
    open_y[:-1] = (network[:, :-1] & network[:, 1:]).T
    tau_x = diffusivity * dt / dx**2
    tau_y = diffusivity * dt / dy**2
    area = dx * dy
    e = excess
    for axis in ((0, 1) if x_first else (1, 0)):
        if axis == 0:
            e_new = _sweep(e, open_x, tau_x)
            fx += tau_x * (e_new[:-1] - e_new[1:]) * open_x[:-1] * area
        else:
            e_new = _sweep(np.ascontiguousarray(e.T), open_y, tau_y).T
            fy += tau_y * (e_new[:, :-1] - e_new[:, 1:]) * open_y[:-1].T * area
        e = e_new
    return fx, fy
