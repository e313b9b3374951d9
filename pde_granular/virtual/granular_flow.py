r"""Bead motion of the virtual experiment: Bingham flow that jams at random close packing.

The beads move with the Bingham law (eq:Bingham)

.. math::

    \vec v_g = -\alpha_B \, \left(|\nabla P| - \nabla P_c\right)_+ \,
               \frac{\nabla P}{|\nabla P|}, \qquad \alpha_B = h^2/\mu_B,

zero where ``|∇P| ≤ ∇P_c`` (the packing is solid there) and inside the channel; the
same ``α_B`` and thresholds advance the channel interface
(:mod:`~pde_granular.virtual.growth`). The solid fraction ``ρ_s`` is carried by a
conservative donor-cell update of the bead mass balance (eq:consmed) on the faces
between packing cells; outer faces (inlet wall, outlet mesh, side walls) let no beads
through. The beads of a cell the channel invades are pushed into its packing
neighbours.

Jamming. Beads cannot pack denser than random close packing ``ρ_max`` (0.64 by
default). Where the predicted solid fraction exceeds it, the flow is made
incompressible by a projection: a potential ψ on the over-full (jammed) cells solves
the discrete Poisson problem

.. math::

    \sum_{nb} (\psi_i - \psi_{nb}) = (\rho^*_i - \rho_{max})\,A,
    \qquad \psi = 0 \text{ on unjammed packing cells},

with no flux through walls and channel, and the face fluxes ``ψ_i − ψ_nb`` carry the
excess through the jammed zone to its unjammed edge. Cells that this fills beyond
``ρ_max`` join the jammed set and the solve is repeated (an active set: one sparse
solve per growth of the set, about 12 per frame once a plug has formed at paper
scale). The jammed zone thus moves as a plug that
compacts the loose packing ahead of it: compaction fronts propagate through the
packing and stop at the outlet mesh, and the bead mass ``Σ ρ_s A`` is conserved to
round-off.

Below ``ρ_max`` the packing is compressible: with a ``compaction_diffusivity`` the
excess over the loose packing spreads ahead between the transport and the projection
(:mod:`~pde_granular.virtual.compressibility`), so that the compaction is spread over a
zone and the projection acts only where that cannot keep up.

Beads (speckles, material points) move with the cell-centred velocity, interpolated
bilinearly, one explicit step per frame; their positions define the exact
frame-to-frame and total Lagrangian displacements that the images show.

Layout: fields are ``[x, y]`` arrays on a cell-centred grid with square or
rectangular cells; SI units throughout. Nothing here imports the analysis code.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numba import njit
from scipy import ndimage

from ..geometry import HeleShawCell
from ..validation import check_bool_array, check_positive
from .compressibility import compaction_fluxes
from .growth import grid_gradient

__all__ = [
    "RANDOM_CLOSE_PACKING",
    "FlowStep",
    "admissible_growth",
    "advect_points",
    "bingham_direction_field",
    "bingham_velocity",
    "deposit_invaded",
    "extend_into_channel",
    "flow_step",
    "interpolate_field",
    "jamming_projection",
    "pressure_gradient_with_channel",
]

#: random close packing of monodisperse spheres (solid volume fraction)
RANDOM_CLOSE_PACKING = 0.64


@dataclass(frozen=True)
class FlowStep:
    """Result of one frame of bead motion.

    Attributes
    ----------
    velocity : numpy.ndarray, shape (2, nx, ny)
        Cell-centred bead velocity ``(v_x, v_y)`` [m/s] during the frame, the mean of
        the face velocities; zero in the channel.
    divergence : numpy.ndarray, shape (nx, ny)
        ``∇·v_g`` [s⁻¹] of the face velocities (finite-volume), zero in the channel.
    solid_fraction : numpy.ndarray, shape (nx, ny)
        Solid (bead) area fraction after the frame, 0 in the channel.
    jammed : numpy.ndarray of bool, shape (nx, ny)
        Cells held at ``ρ_max`` by the projection in this frame.
    solves : int
        Sparse Poisson solves of the projection.
    overflow : float
        Bead area [m²] the projection could not place (a jammed zone enclosed by
        walls and channel); 0 in a healthy run.
    spreading_divergence : numpy.ndarray, shape (nx, ny)
        The part of ``divergence`` [s⁻¹] that the compaction spreading carries.
    """

    velocity: np.ndarray
    divergence: np.ndarray
    solid_fraction: np.ndarray
    jammed: np.ndarray
    solves: int
    overflow: float
    spreading_divergence: np.ndarray


def _spacings(spacing) -> tuple[float, float]:
    if np.ndim(spacing) == 0:
        d = check_positive("spacing", spacing)
        return d, d
    dx, dy = spacing
    return check_positive("spacing[0]", dx), check_positive("spacing[1]", dy)


def bingham_direction_field(grad_x, grad_y, threshold) -> np.ndarray:
    """``−(|∇P| − ∇P_c)₊ ∇P/|∇P|`` [Pa/m]: the Bingham velocity per unit mobility.

    Parameters
    ----------
    grad_x, grad_y : array_like
        Pressure gradient components [Pa/m]; NaN (e.g. inside the channel) gives 0.
    threshold : float or array_like
        Displacement threshold ``∇P_c`` [Pa/m].

    Returns
    -------
    numpy.ndarray, shape ``(2,) + grad_x.shape``
    """
    gx = np.asarray(grad_x, dtype=float)
    gy = np.asarray(grad_y, dtype=float)
    if gx.shape != gy.shape:
        raise ValueError(f"`grad_x` {gx.shape} and `grad_y` {gy.shape} must have one shape")
    thr = np.broadcast_to(np.asarray(threshold, dtype=float), gx.shape)
    if not np.all(np.isfinite(thr)) or np.any(thr < 0):
        raise ValueError("`threshold` must be finite and non-negative [Pa/m]")
    mag = np.hypot(gx, gy)
    excess = np.where(np.isfinite(mag), np.clip(mag - thr, 0.0, None), 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(excess > 0, -excess / mag, 0.0)
    return np.stack([scale * np.nan_to_num(gx), scale * np.nan_to_num(gy)])


def bingham_velocity(grad_x, grad_y, threshold, mobility: float) -> np.ndarray:
    """Bingham bead velocity ``v = −α_B (|∇P| − ∇P_c)₊ ∇P/|∇P|`` [m/s] (eq:Bingham).

    Parameters
    ----------
    grad_x, grad_y : array_like
        Pressure gradient [Pa/m].
    threshold : float or array_like
        ``∇P_c`` [Pa/m].
    mobility : float
        ``α_B = h²/μ_B`` [m²/(Pa s)]; the paper's fit gives ``α ≈ 9.8e-7 t/t_c``.

    Returns
    -------
    numpy.ndarray, shape ``(2,) + grad_x.shape``
        ``(v_x, v_y)`` [m/s], zero where ``|∇P| ≤ ∇P_c``.
    """
    mobility = check_positive("mobility", mobility, allow_zero=True)
    return mobility * bingham_direction_field(grad_x, grad_y, threshold)


def pressure_gradient_with_channel(pressure, channel_mask, spacing, p_in, p_out=0.0):
    """``(∂P/∂x, ∂P/∂y)`` [Pa/m] with the channel held at ``p_in`` and NaN inside it."""
    mask = np.asarray(channel_mask, dtype=bool)
    gx, gy = grid_gradient(pressure, spacing, p_in, p_out, mask)
    gx[mask] = np.nan
    gy[mask] = np.nan
    return gx, gy


def deposit_invaded(solid_fraction, old_mask, new_mask, direction=None) -> np.ndarray:
    """Move the beads of newly invaded cells into their packing neighbours.

    Each invaded cell hands its beads to the face neighbours that are still packing,
    in proportion to the part of the Bingham field ``direction`` pointing away from
    it (equal shares where none does); a cell with no packing neighbour hands them to
    the nearest packing cell. Bead mass is conserved exactly.

    Parameters
    ----------
    solid_fraction : array_like, shape (nx, ny)
    old_mask, new_mask : array_like of bool
        Channel before and after the frame's growth (``new`` contains ``old``).
    direction : array_like, shape (2, nx, ny), optional
        Bingham field per unit mobility [Pa/m].

    Returns
    -------
    numpy.ndarray
        The solid fraction after the deposit, 0 in the new channel.
    """
    rho = np.array(solid_fraction, dtype=float)
    old = check_bool_array("old_mask", old_mask, rho.shape)
    new = check_bool_array("new_mask", new_mask, rho.shape)
    if np.any(old & ~new):
        raise ValueError("`new_mask` must contain `old_mask`: the channel only grows")
    opened = np.argwhere(new & ~old)
    rho[old] = 0.0
    if opened.size == 0:
        return rho
    nx, ny = rho.shape
    free = ~new
    if not free.any():
        raise ValueError("the channel fills the whole cell: its beads have nowhere to go")
    w = np.zeros((2,) + rho.shape) if direction is None else np.asarray(direction, float)
    nearest = None
    for i, j in opened:
        mass = rho[i, j]
        rho[i, j] = 0.0
        if mass == 0.0:
            continue
        targets, weights = [], []
        for di, dj, comp, sign in ((1, 0, 0, 1), (-1, 0, 0, -1), (0, 1, 1, 1), (0, -1, 1, -1)):
            a, b = i + di, j + dj
            if 0 <= a < nx and 0 <= b < ny and free[a, b]:
                targets.append((a, b))
                weights.append(max(sign * w[comp, a, b], 0.0))
        if not targets:
            if nearest is None:
                _, nearest = ndimage.distance_transform_edt(new, return_indices=True)
            targets, weights = [(nearest[0][i, j], nearest[1][i, j])], [1.0]
        wsum = float(sum(weights))
        shares = [1.0 / len(targets)] * len(targets) if wsum <= 0 else [x / wsum for x in weights]
        for (a, b), s in zip(targets, shares):
            rho[a, b] += mass * s
    return rho


def _face_fluxes(rho, vel, free, dt, dx, dy, limit=0.9):
    """Donor-cell bead area crossing each interior face in one frame [m²].

    ``vel`` is the cell-centred velocity; face velocities are the mean of the two
    cells. Fluxes leaving a cell are scaled so that it keeps at least ``1 − limit`` of
    its beads (keeps ρ ≥ 0 at any velocity, and conserves mass since each face flux
    is counted once with either sign).
    """
    ux = 0.5 * (vel[0][:-1] + vel[0][1:]) * (free[:-1] & free[1:])
    uy = 0.5 * (vel[1][:, :-1] + vel[1][:, 1:]) * (free[:, :-1] & free[:, 1:])
    fx = np.where(ux > 0, ux * rho[:-1], ux * rho[1:]) * dy * dt
    fy = np.where(uy > 0, uy * rho[:, :-1], uy * rho[:, 1:]) * dx * dt
    out = np.zeros_like(rho)
    out[:-1] += np.clip(fx, 0, None)
    out[1:] += np.clip(-fx, 0, None)
    out[:, :-1] += np.clip(fy, 0, None)
    out[:, 1:] += np.clip(-fy, 0, None)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(out > 0, np.minimum(1.0, limit * rho * dx * dy / out), 1.0)
    fx = np.where(fx > 0, fx * scale[:-1], fx * scale[1:])
    fy = np.where(fy > 0, fy * scale[:, :-1], fy * scale[:, 1:])
    return fx, fy


def _apply(rho, fx, fy, area):
    change = np.zeros_like(rho)
    change[:-1] -= fx
    change[1:] += fx
    change[:, :-1] -= fy
    change[:, 1:] += fy
    return rho + change / area


def _dilate(mask) -> np.ndarray:
    """The mask and its face neighbours (``ndimage.binary_dilation`` with the cross)."""
    out = mask.copy()
    out[1:] |= mask[:-1]
    out[:-1] |= mask[1:]
    out[:, 1:] |= mask[:, :-1]
    out[:, :-1] |= mask[:, 1:]
    return out


def jamming_projection(solid_fraction, channel_mask, spacing, *,
                       packing_limit: float = RANDOM_CLOSE_PACKING,
                       max_iterations: int = 100):
    """Correction fluxes that bring every cell down to ``packing_limit``.

    Solves the active-set Poisson problem of the module docstring. The correction
    fluxes only move beads, so ``Σ ρ`` is unchanged.

    Parameters
    ----------
    solid_fraction : array_like, shape (nx, ny)
        Predicted solid fraction, possibly above the limit.
    channel_mask : array_like of bool
        Channel cells (no beads, no flux).
    spacing : float or (float, float)
        Grid spacing [m].
    packing_limit : float
        Largest solid fraction ``ρ_max``.
    max_iterations : int
        Bound on the active-set iterations.

    Returns
    -------
    gx, gy : numpy.ndarray
        Bead area [m²] moved across the x faces ``(nx−1, ny)`` and y faces
        ``(nx, ny−1)``, positive towards larger index.
    jammed : numpy.ndarray of bool
        The final active set.
    solves : int
        Number of sparse solves.
    overflow : float
        Excess bead area [m²] left where a jammed zone has no unjammed neighbour.
    """
    dx, dy = _spacings(spacing)
    area = dx * dy
    rho = np.array(solid_fraction, dtype=float)
    chan = check_bool_array("channel_mask", channel_mask, rho.shape)
    free = ~chan
    nx, ny = rho.shape
    gx = np.zeros((nx - 1, ny))
    gy = np.zeros((nx, ny - 1))
    tol = 1e-12
    jammed = free & (rho > packing_limit + tol)
    solves = 0
    open_x = free[:-1] & free[1:]
    open_y = free[:, :-1] & free[:, 1:]
    # packing neighbours of each cell (the Poisson diagonal)
    degree = np.zeros(rho.shape)
    degree[:-1] += open_x
    degree[1:] += open_x
    degree[:, :-1] += open_y
    degree[:, 1:] += open_y
    for _ in range(max_iterations):
        rows = np.flatnonzero(jammed.any(axis=1))
        if rows.size == 0:
            break
        cols = np.flatnonzero(jammed.any(axis=0))
        # Everything an iteration touches (the edge cells, the faces the fluxes cross,
        # the cells they fill) lies within one cell of the jammed set, and cells
        # outside it keep their ρ ≤ ρ_max + tol: so the iteration runs on the jammed
        # set's bounding box grown by one cell, a small part of the grid
        box = (slice(max(rows[0] - 1, 0), rows[-1] + 2), slice(max(cols[0] - 1, 0), cols[-1] + 2))
        jam = jammed[box]
        fr = free[box]
        r = rho[box]
        ox, oy = open_x[box[0].start:box[0].stop - 1, box[1]], open_y[box[0], box[1].start:box[1].stop - 1]
        labels, n_comp = ndimage.label(jam)
        # a jammed component needs an unjammed packing neighbour to shed its excess
        edge = _dilate(jam) & fr & ~jam
        sheds = np.unique(labels[_dilate(edge) & jam])
        trapped = jam & ~np.isin(labels, sheds[sheds > 0])
        active = jam & ~trapped
        if not active.any():
            break
        index = -np.ones(r.shape, dtype=np.int64)
        n = int(active.sum())
        index[active] = np.arange(n)
        ii = index[active]
        rows_m = [ii]
        cols_m = [ii]
        vals = [degree[box][active]]
        for sl_a, sl_b, opened in (((slice(0, -1), slice(None)), (slice(1, None), slice(None)), ox),
                                   ((slice(None), slice(0, -1)), (slice(None), slice(1, None)), oy)):
            ia, ib = index[sl_a], index[sl_b]
            both = opened & (ia >= 0) & (ib >= 0)
            rows_m += [ia[both], ib[both]]
            cols_m += [ib[both], ia[both]]
            vals += [-np.ones(both.sum()), -np.ones(both.sum())]
        matrix = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows_m), np.concatenate(cols_m))),
                               shape=(n, n))
        rhs = (r[active] - packing_limit) * area
        # the matrix is symmetric and diagonally dominant: a symmetric fill-reducing
        # order and no pivoting (two thirds of the time of spsolve's column order here)
        psi_active = spla.splu(matrix, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                               options=dict(SymmetricMode=True)).solve(rhs)
        solves += 1
        psi = np.zeros(r.shape)
        psi[active] = psi_active
        # flux from cell a to cell b = ψ_a − ψ_b on open faces touching the active set
        touch_x = ox & (active[:-1] | active[1:])
        touch_y = oy & (active[:, :-1] | active[:, 1:])
        cx = np.where(touch_x, psi[:-1] - psi[1:], 0.0)
        cy = np.where(touch_y, psi[:, :-1] - psi[:, 1:], 0.0)
        gx[box[0].start:box[0].stop - 1, box[1]] += cx
        gy[box[0], box[1].start:box[1].stop - 1] += cy
        r = _apply(r, cx, cy, area)
        # round-off: the active cells are at the limit by construction
        r[active] = np.minimum(r[active], packing_limit)
        rho[box] = r
        grown = fr & ~jam & (r > packing_limit + tol)
        if not grown.any():
            break
        jammed[box] |= grown
    # excess left where a jammed zone is enclosed by walls and channel
    overflow = float(np.clip(rho[free] - packing_limit, 0, None).sum() * area)
    return gx, gy, jammed, solves, overflow


def admissible_growth(solid_fraction, old_mask, new_mask, cell_area: float,
                      packing_limit: float = RANDOM_CLOSE_PACKING,
                      max_rounds: int = 50) -> np.ndarray:
    """The new channel without the invaded cells whose beads could not be packed.

    The beads of an invaded cell go into the packing component (face-connected packing
    cells) next to it. When a component cannot hold its own beads plus those of the
    invaded cells next to it at ``packing_limit``, those cells are given back to the
    packing (they stay closed this frame); this is repeated until every component can
    hold its beads. It keeps the jamming projection solvable: a jammed zone then
    always has room to shed its excess into, and the channel stops growing where the
    packing is jammed throughout.

    Parameters
    ----------
    solid_fraction : array_like, shape (nx, ny)
        Solid fraction before the frame.
    old_mask, new_mask : array_like of bool
        Channel before and after the proposed growth.
    cell_area : float
        Area of one cell [m²].
    packing_limit : float
        ``ρ_max``.
    max_rounds : int
        Bound on the repetitions.

    Returns
    -------
    numpy.ndarray of bool
        The admissible new channel (contains ``old_mask``).
    """
    rho = np.asarray(solid_fraction, dtype=float)
    old = check_bool_array("old_mask", old_mask, rho.shape)
    new = check_bool_array("new_mask", new_mask, rho.shape).copy()
    for _ in range(max_rounds):
        opened = new & ~old
        if not opened.any():
            break
        labels, n = ndimage.label(~new)
        if n == 0:
            return old.copy()
        index = np.arange(1, n + 1)
        beads = ndimage.sum(np.where(new, 0.0, rho), labels, index)
        cells = ndimage.sum(~new, labels, index)
        # each opened cell's beads are counted in every component it touches
        extra = np.zeros(n + 1)
        pad = np.pad(labels, 1)
        for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            nb = pad[1 + di: pad.shape[0] - 1 + di, 1 + dj: pad.shape[1] - 1 + dj]
            hit = opened & (nb > 0)
            np.add.at(extra, nb[hit], rho[hit])
        full = np.zeros(n + 1, dtype=bool)
        full[1:] = beads + extra[1:] > packing_limit * cells * (1 - 1e-12)
        if not full.any():
            break
        revert = np.zeros_like(new)
        for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            nb = pad[1 + di: pad.shape[0] - 1 + di, 1 + dj: pad.shape[1] - 1 + dj]
            revert |= opened & full[nb]
        # an opened cell with no packing neighbour goes with its nearest component
        lonely = opened
        for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            nb = pad[1 + di: pad.shape[0] - 1 + di, 1 + dj: pad.shape[1] - 1 + dj]
            lonely = lonely & (nb == 0)
        if lonely.any():
            _, (ii, jj) = ndimage.distance_transform_edt(new, return_indices=True)
            revert |= lonely & full[labels[ii, jj]]
        if not revert.any():
            break
        new &= ~revert
    return new


def flow_step(
    solid_fraction,
    old_mask,
    new_mask,
    pressure,
    threshold,
    spacing,
    dt: float,
    *,
    mobility: float,
    p_in: float,
    p_out: float = 0.0,
    packing_limit: float = RANDOM_CLOSE_PACKING,
    compaction_diffusivity: float = 0.0,
    loose_fraction=None,
    x_first: bool = True,
) -> FlowStep:
    """Move the beads for one frame: deposit, Bingham transport, compaction spreading,
    jamming projection.

    Parameters
    ----------
    solid_fraction : array_like, shape (nx, ny)
        Solid area fraction before the frame (0 in the old channel).
    old_mask, new_mask : array_like of bool
        Channel before and after the frame's growth.
    pressure : array_like, shape (nx, ny)
        Pore overpressure driving the frame [Pa].
    threshold : float or array_like
        ``∇P_c`` [Pa/m].
    spacing : float or (float, float)
        Grid spacing [m].
    dt : float
        Frame interval [s].
    mobility : float
        ``α_B`` [m²/(Pa s)].
    p_in, p_out : float
        Inlet and outlet overpressure [Pa].
    packing_limit : float
        Random close packing ``ρ_max``.
    compaction_diffusivity : float
        ``D_c`` [m²/s] of the packing's compressibility below ``ρ_max``
        (:mod:`~pde_granular.virtual.compressibility`); 0 (default) compacts in a
        shock at the jamming front.
    loose_fraction : float or array_like, optional
        ``ρ_loose`` of that closure (a number, or the poured packing cell by cell);
        required when ``compaction_diffusivity > 0``.
    x_first : bool
        Sweep order of the compaction spreading (alternate it between frames).

    Returns
    -------
    FlowStep
    """
    dx, dy = _spacings(spacing)
    dt = check_positive("dt", dt)
    mobility = check_positive("mobility", mobility, allow_zero=True)
    area = dx * dy
    rho0 = np.array(solid_fraction, dtype=float)
    new = check_bool_array("new_mask", new_mask, rho0.shape)
    free = ~new
    gx, gy = pressure_gradient_with_channel(pressure, new, (dx, dy), p_in, p_out)
    w = bingham_direction_field(gx, gy, threshold)
    w[:, new] = 0.0
    rho = deposit_invaded(rho0, old_mask, new, w)
    vel_star = mobility * w
    fx, fy = _face_fluxes(rho, vel_star, free, dt, dx, dy)
    rho = _apply(rho, fx, fy, area)
    sx, sy = np.zeros_like(fx), np.zeros_like(fy)
    if compaction_diffusivity > 0:
        if loose_fraction is None:
            raise ValueError("`loose_fraction` is required with a `compaction_diffusivity`")
        sx, sy = compaction_fluxes(rho, new, (dx, dy), dt, diffusivity=compaction_diffusivity,
                                   loose_fraction=loose_fraction, x_first=x_first)
        rho = _apply(rho, sx, sy, area)
    cx, cy, jammed, solves, overflow = jamming_projection(
        rho, new, (dx, dy), packing_limit=packing_limit)
    rho = _apply(rho, cx, cy, area)
    rho[new] = 0.0
    # face velocities of the total flux (transport + spreading + projection), per unit
    # of the solid fraction next to the face; a floor keeps the velocity of the last
    # beads leaving a cell finite
    floor = 0.25 * packing_limit
    rx = np.maximum(0.5 * (rho[:-1] + rho[1:]), floor) * dy * dt
    ry = np.maximum(0.5 * (rho[:, :-1] + rho[:, 1:]), floor) * dx * dt
    ux, uy = (fx + sx + cx) / rx, (fy + sy + cy) / ry
    vel = np.zeros((2,) + rho.shape)
    vel[0, :-1] += 0.5 * ux
    vel[0, 1:] += 0.5 * ux
    vel[1, :, :-1] += 0.5 * uy
    vel[1, :, 1:] += 0.5 * uy
    vel[:, new] = 0.0
    div = _face_divergence(ux, uy, dx, dy, new)
    spreading = _face_divergence(sx / rx, sy / ry, dx, dy, new)
    return FlowStep(vel, div, rho, jammed, solves, overflow, spreading)


def _face_divergence(ux, uy, dx, dy, channel_mask):
    div = np.zeros(channel_mask.shape)
    div[:-1] += ux / dx
    div[1:] -= ux / dx
    div[:, :-1] += uy / dy
    div[:, 1:] -= uy / dy
    div[channel_mask] = 0.0
    return div


def extend_into_channel(field, channel_mask, depth: float = 2.0) -> np.ndarray:
    """Copy the nearest packing value into channel cells up to ``depth`` cells away.

    The beads pushed out of an opening cell move with the packing next to it; beyond
    ``depth`` cells the channel holds 0. Works on the trailing two axes.
    """
    f = np.array(field, dtype=float)
    mask = np.asarray(channel_mask, dtype=bool)
    if not mask.any() or mask.all():
        return f
    dist, (ii, jj) = ndimage.distance_transform_edt(mask, return_indices=True)
    near = mask & (dist <= depth)
    far = mask & ~near
    out = f.copy()
    out[..., near] = f[..., ii[near], jj[near]]
    out[..., far] = 0.0
    return out


@njit(cache=True)
def _bilinear(fields, fi, fj, out):
    # map_coordinates(order=1, mode="nearest") of every field at the same points:
    # the weights are computed once per point, not once per field
    nf, nx, ny = fields.shape
    for p in range(fi.size):
        x = min(max(fi[p], 0.0), nx - 1.0)
        y = min(max(fj[p], 0.0), ny - 1.0)
        i0 = min(int(np.floor(x)), nx - 1)
        j0 = min(int(np.floor(y)), ny - 1)
        i1 = min(i0 + 1, nx - 1)
        j1 = min(j0 + 1, ny - 1)
        tx = x - i0
        ty = y - j0
        for f in range(nf):
            g = fields[f]
            out[f, p] = ((1.0 - tx) * ((1.0 - ty) * g[i0, j0] + ty * g[i0, j1])
                         + tx * ((1.0 - ty) * g[i1, j0] + ty * g[i1, j1]))


def interpolate_field(field, cell: HeleShawCell, x, y) -> np.ndarray:
    """Bilinear interpolation of a cell-centred ``[x, y]`` field at points ``(x, y)`` [m].

    Points beyond the outermost cell centres take the edge value.
    """
    f = np.asarray(field, dtype=float)
    dx, dy = cell.spacings
    fi = np.ravel(np.asarray(x, dtype=float) / dx - 0.5)
    fj = np.ravel(np.asarray(y, dtype=float) / dy - 0.5)
    lead = f.shape[:-2]
    flat = np.ascontiguousarray(f.reshape((-1,) + f.shape[-2:]))
    out = np.empty((flat.shape[0], fi.size))
    _bilinear(flat, np.ascontiguousarray(fi), np.ascontiguousarray(fj), out)
    return out.reshape(lead + np.shape(np.asarray(x)))


def advect_points(x, y, velocity, cell: HeleShawCell, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Move material points one frame with the frame's velocity [m/s].

    One explicit step ``X ← X + v(X) dt`` with bilinearly interpolated ``v``; this step
    *defines* the virtual beads' motion, so the displacement it returns is exact truth
    for the rendered images, whatever its error against a continuous flow.

    Parameters
    ----------
    x, y : array_like
        Current positions [m].
    velocity : array_like, shape (2, nx, ny)
    cell : HeleShawCell
    dt : float
        Frame interval [s].

    Returns
    -------
    (x, y) : new positions [m], clipped to the cell.
    """
    dt = check_positive("dt", dt, allow_zero=True)
    v = interpolate_field(velocity, cell, x, y)
    xn = np.clip(np.asarray(x, dtype=float) + v[0] * dt, 0.0, cell.length)
    yn = np.clip(np.asarray(y, dtype=float) + v[1] * dt, 0.0, cell.width)
    return xn, yn
