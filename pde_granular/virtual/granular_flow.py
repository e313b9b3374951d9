r"""Bead motion of the virtual experiment: Bingham flow with bead-conserving compaction.

The beads ahead of the channel move along ``−∇P`` with the Bingham law (eq:Bingham)

.. math::

    \vec v_g = -\lambda \, \left(|\nabla P| - \nabla P_c\right)_+ \,
               \frac{\nabla P}{|\nabla P|}, \qquad \lambda = h^2/\mu_B,

zero where ``|∇P| ≤ ∇P_c`` (the packing is solid there) and zero inside the channel.
The mobility ``λ`` of each frame is not a free parameter: the beads that sat in the
cells the channel opened during the frame are pushed into the packing across the
channel interface, so ``λ`` is chosen such that the area flux of the bead velocity
through the interface equals the channel area gained. The outer faces (inlet wall,
outlet mesh, side walls) let no beads through, so the packing compacts against the
outlet: its area shrinks by exactly the channel area gained, its mean solid fraction
rises as in eq:porosity, and the divergence of the displacement integrates to minus
the area gained.

The solid fraction is carried on the grid by a conservative donor-cell finite-volume
update, and the mass of the newly opened cells enters the interface cells in
proportion to their inflow, so the bead mass ``Σ ρ_s · cell area`` is conserved to
round-off. Beads (speckles, material points) are moved with the same velocity,
interpolated bilinearly, one explicit step per frame; their positions define the
exact frame-to-frame and total Lagrangian displacements that the images show.

This is a sane kinematic model, not a calibrated rheology: the emerging ``λ`` is of
the order of, not equal to, the paper's ``α ≈ 9.8 (t/t_c) cm²/(kPa s)`` (eq:alphafit).
Layout: fields are ``[x, y]`` arrays on the cell-centred grid of
:class:`~pde_granular.geometry.HeleShawCell`; SI units throughout.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from ..validation import check_bool_array, check_positive
from ..analysis.profiles import pressure_gradient
from ..geometry import HeleShawCell

__all__ = [
    "FlowStep",
    "bingham_velocity",
    "bingham_direction_field",
    "interface_inflow",
    "compaction_step",
    "extend_into_channel",
    "interpolate_field",
    "advect_points",
    "pressure_gradient_with_channel",
]


@dataclass(frozen=True)
class FlowStep:
    """Result of one frame of bead motion.

    Attributes
    ----------
    velocity : numpy.ndarray, shape (2, nx, ny)
        Bead velocity ``(v_x, v_y)`` [m/s] during the frame, zero in the channel.
    mobility : float
        ``λ = h²/μ_B`` [m²/(Pa s)] of the frame (0 when the channel did not grow).
    solid_fraction : numpy.ndarray, shape (nx, ny)
        Solid (bead) area fraction after the frame, 0 in the channel.
    area_gained : float
        Channel area opened during the frame [m²].
    """

    velocity: np.ndarray
    mobility: float
    solid_fraction: np.ndarray
    area_gained: float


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
    """Bingham bead velocity ``v = −λ (|∇P| − ∇P_c)₊ ∇P/|∇P|`` [m/s] (eq:Bingham).

    Parameters
    ----------
    grad_x, grad_y : array_like
        Pressure gradient [Pa/m].
    threshold : float or array_like
        ``∇P_c`` [Pa/m].
    mobility : float
        ``λ = h²/μ_B`` [m²/(Pa s)]; the paper's fit gives ``α ≈ 9.8e-7 t/t_c``.

    Returns
    -------
    numpy.ndarray, shape ``(2,) + grad_x.shape``
        ``(v_x, v_y)`` [m/s], zero where ``|∇P| ≤ ∇P_c``.
    """
    mobility = check_positive("mobility", mobility, allow_zero=True)
    return mobility * bingham_direction_field(grad_x, grad_y, threshold)


def interface_inflow(direction, channel_mask, spacing) -> np.ndarray:
    """Area inflow rate per unit mobility into each packing cell from the channel.

    For every face between a channel cell and a packing cell, the inflow is the part
    of the packing cell's Bingham field pointing away from the channel, times the face
    length: ``max(w·n, 0) · L`` [m²/s per m²/(Pa s)]. The inlet face is a wall for the
    beads and contributes nothing.

    Parameters
    ----------
    direction : array_like, shape (2, nx, ny)
        Bingham field from :func:`bingham_direction_field` [Pa/m].
    channel_mask : array_like of bool, shape (nx, ny)
    spacing : float or (float, float)

    Returns
    -------
    numpy.ndarray, shape (nx, ny)
        Inflow of each packing cell (0 elsewhere).
    """
    w = np.asarray(direction, dtype=float)
    mask = check_bool_array("channel_mask", channel_mask, w.shape[1:])
    dx, dy = _spacings(spacing)
    wx, wy = w[0], w[1]
    free = ~mask
    q = np.zeros(mask.shape)
    # channel on the left (x−) of a packing cell: inflow along +x
    left = np.zeros_like(mask)
    left[1:] = mask[:-1] & free[1:]
    q += np.where(left, np.clip(wx, 0, None), 0.0) * dy
    right = np.zeros_like(mask)
    right[:-1] = mask[1:] & free[:-1]
    q += np.where(right, np.clip(-wx, 0, None), 0.0) * dy
    below = np.zeros_like(mask)
    below[:, 1:] = mask[:, :-1] & free[:, 1:]
    q += np.where(below, np.clip(wy, 0, None), 0.0) * dx
    above = np.zeros_like(mask)
    above[:, :-1] = mask[:, 1:] & free[:, :-1]
    q += np.where(above, np.clip(-wy, 0, None), 0.0) * dx
    return q


def _advect(rho, wx, wy, free, factor, dx, dy):
    """Donor-cell update of ``rho`` by the field ``factor · w`` (factor = λ·dt) in place.

    Only faces between two packing cells carry flux; outer faces are closed. The mass
    leaving one cell is exactly the mass entering its neighbour, so the total is kept
    to round-off.
    """
    area = dx * dy
    # x faces between (i, j) and (i+1, j)
    ux = 0.5 * (wx[:-1] + wx[1:]) * factor
    open_x = free[:-1] & free[1:]
    fx = np.where(ux > 0, ux * rho[:-1], ux * rho[1:]) * dy * open_x
    uy = 0.5 * (wy[:, :-1] + wy[:, 1:]) * factor
    open_y = free[:, :-1] & free[:, 1:]
    fy = np.where(uy > 0, uy * rho[:, :-1], uy * rho[:, 1:]) * dx * open_y
    change = np.zeros_like(rho)
    change[:-1] -= fx
    change[1:] += fx
    change[:, :-1] -= fy
    change[:, 1:] += fy
    rho += change / area


def compaction_step(
    solid_fraction,
    old_mask,
    new_mask,
    direction,
    spacing,
    dt: float,
    *,
    courant: float = 0.5,
) -> FlowStep:
    """Move the beads for one frame so that the packing absorbs the opened channel.

    Parameters
    ----------
    solid_fraction : array_like, shape (nx, ny)
        Solid area fraction before the frame (0 in the old channel).
    old_mask, new_mask : array_like of bool
        Channel before and after the frame's growth; ``new_mask`` must contain
        ``old_mask``.
    direction : array_like, shape (2, nx, ny)
        Bingham field per unit mobility [Pa/m] of the frame, from
        :func:`bingham_direction_field` with the new channel at ``p_in``.
    spacing : float or (float, float)
        Grid spacing [m].
    dt : float
        Frame interval [s].
    courant : float
        Largest fraction of a cell's beads moved out in one sub-step of the donor-cell
        update (sub-steps keep the solid fraction non-negative).

    Returns
    -------
    FlowStep
    """
    dx, dy = _spacings(spacing)
    dt = check_positive("dt", dt)
    rho = np.array(solid_fraction, dtype=float)
    old = check_bool_array("old_mask", old_mask, rho.shape)
    new = check_bool_array("new_mask", new_mask, rho.shape)
    if np.any(old & ~new):
        raise ValueError("`new_mask` must contain `old_mask`: the channel only grows")
    w = np.array(direction, dtype=float)
    if w.shape != (2,) + rho.shape:
        raise ValueError(f"`direction` must have shape {(2,) + rho.shape}, got {w.shape}")
    free = ~new
    w[:, new] = 0.0
    area = dx * dy
    opened = new & ~old
    area_gained = float(np.count_nonzero(opened)) * area
    mass = float(rho[opened].sum()) * area
    rho[new] = 0.0
    if area_gained == 0.0:
        return FlowStep(np.zeros_like(w), 0.0, rho, 0.0)

    q = interface_inflow(w, new, (dx, dy))
    total = float(q.sum())
    if total <= 0.0:
        # the new interface is everywhere below threshold: the beads of the opened
        # cells are shoved into their packing neighbours without a flow field
        near = ndimage.binary_dilation(opened) & free
        if not near.any():
            near = free
        rho[near] += mass / (area * np.count_nonzero(near))
        return FlowStep(np.zeros_like(w), 0.0, rho, area_gained)

    mobility = area_gained / (dt * total)
    speed = np.abs(0.5 * (w[0][:-1] + w[0][1:])).max(initial=0.0) / dx + np.abs(
        0.5 * (w[1][:, :-1] + w[1][:, 1:])
    ).max(initial=0.0) / dy
    n_sub = max(1, int(math.ceil(mobility * dt * speed / courant)))
    source = mass * q / total / area / n_sub  # solid fraction added per sub-step
    for _ in range(n_sub):
        rho += source
        _advect(rho, w[0], w[1], free, mobility * dt / n_sub, dx, dy)
    return FlowStep(mobility * w, float(mobility), rho, area_gained)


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


def interpolate_field(field, cell: HeleShawCell, x, y) -> np.ndarray:
    """Bilinear interpolation of a cell-centred ``[x, y]`` field at points ``(x, y)`` [m].

    Points beyond the outermost cell centres take the edge value.
    """
    f = np.asarray(field, dtype=float)
    dx, dy = cell.spacings
    fi = np.asarray(x, dtype=float) / dx - 0.5
    fj = np.asarray(y, dtype=float) / dy - 0.5
    coords = np.stack([np.ravel(fi), np.ravel(fj)])
    lead = f.shape[:-2]
    flat = f.reshape((-1,) + f.shape[-2:])
    out = np.stack([
        ndimage.map_coordinates(g, coords, order=1, mode="nearest") for g in flat
    ])
    return out.reshape(lead + np.shape(fi))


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


def pressure_gradient_with_channel(pressure, channel_mask, spacing, p_in, p_out=0.0):
    """``(∂P/∂x, ∂P/∂y)`` [Pa/m] with the channel held at ``p_in`` and NaN inside it."""
    p = np.array(getattr(pressure, "data", pressure), dtype=float)
    mask = np.asarray(channel_mask, dtype=bool)
    p[mask] = p_in
    return pressure_gradient(p, spacing, p_in, p_out, channel_mask=mask)
