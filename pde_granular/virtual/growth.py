r"""Channel growth of the virtual experiment: a linear Bingham front on disordered thresholds.

Appendix A3 of the paper starts from the Bingham law (eq:Bingham): the packing at the
air–solid interface moves, and the interface advances, with the local speed

.. math::

    v_i = \alpha_B \left(|\nabla P|_i - \nabla P_{c,i}\right)_+,
    \qquad \alpha_B = h^2/\mu_B,

which is *linear* in the excess gradient. The threshold :math:`\nabla P_c` is a frozen
random field, flat on ``[∇P_min, ∇P_max]`` (eq:DBM_1). Averaged over that disorder
(eq:DBM_2) the mean interface speed is quadratic in the gradient inside the
disorder band (eq:DBM_4, eq:DBM_6: a dielectric breakdown model with η = 2) and
linear far above it (eq:DBM_5, eq:DBM_7: η = 1). So η is not put in here: it
emerges, and :func:`mean_interface_speed` gives the law it should follow.

Each interface cell carries an invaded fraction ``f`` that grows by ``v Δt / Δx``;
the cell becomes channel when ``f`` reaches 1. The number of cells invaded in a frame
therefore follows from the local speeds and the frame time, and it depends on the
injection pressure and on the pressure field, as in the experiment. A frame is cut
into sub-steps so that no cell advances more than one cell per sub-step; within a
frame the pore pressure is frozen except that newly invaded cells are at ``p_in``.

Conventions: masks are boolean arrays in py-pde's ``[x, y]`` layout (True = channel);
the inlet face ``x = 0`` holds the injection pressure and counts as channel, so the
cells of the first column are always on the interface, and every cell added is either
in that column or shares a face with the channel. The channel therefore stays
connected to the inlet and only grows. This module imports nothing from the analysis
code it is meant to check; its gradient is its own.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..validation import check_bool_array, check_positive

__all__ = [
    "DEFAULT_FLUIDISATION_TIME",
    "DEFAULT_MOBILITY",
    "DEFAULT_THRESHOLD_MAX",
    "DEFAULT_THRESHOLD_MIN",
    "GrowthStep",
    "advance_interface",
    "grid_gradient",
    "inlet_connected",
    "interface_cells",
    "interface_speed",
    "mean_interface_speed",
    "threshold_field",
]

#: α_B = h²/μ_B [m²/(Pa s)] reached at the end of the mobility ramp: the paper's fit is
#: 9.8 (t/t_c) cm²/(kPa s) = 9.8e-7 t/t_c before t_c and 41.68 e^{-1.61 t/t_c}
#: cm²/(kPa s) after (eq:alphafit, eq:effvisc1, Fig. frontC).
DEFAULT_MOBILITY = 9.8e-7
#: Time [s] over which the mobility ramps linearly from 0 to α_B: the median of the
#: paper's t_c (380, 240, 230, 250, 170 ms at 50–250 kPa), since its α grows as t/t_c.
DEFAULT_FLUIDISATION_TIME = 0.24
#: ∇P_min, ∇P_max [Pa/m] (1 kPa/cm = 1e5 Pa/m): the paper's fitted threshold reaches
#: 1–2 kPa/cm at t_c (Fig. frontD), and the mean gradient p_in/L of 0.7–3.6 kPa/cm must
#: fall inside the band for the disorder to select the growth (eq:DBM_4). A band up
#: to the early fitted 10–15 kPa/cm stalls every interface below 250 kPa on this model.
DEFAULT_THRESHOLD_MIN = 0.2e5
DEFAULT_THRESHOLD_MAX = 5e5


def _rng(rng) -> np.random.Generator:
    if not isinstance(rng, np.random.Generator):
        raise TypeError(
            f"`rng` must be a numpy.random.Generator (np.random.default_rng(seed)), got "
            f"{type(rng).__name__}"
        )
    return rng


def _mask(name: str, value, shape=None) -> np.ndarray:
    arr = np.asarray(value)
    if arr.ndim != 2:
        raise ValueError(f"`{name}` must be a 2-D mask [x, y], got shape {arr.shape}")
    return check_bool_array(name, arr, arr.shape if shape is None else shape)


def _spacings(spacing) -> tuple[float, float]:
    if np.ndim(spacing) == 0:
        d = check_positive("spacing", spacing)
        return d, d
    dx, dy = spacing
    return check_positive("spacing[0]", dx), check_positive("spacing[1]", dy)


def threshold_field(
    shape: tuple[int, int],
    rng: np.random.Generator,
    *,
    minimum: float = DEFAULT_THRESHOLD_MIN,
    maximum: float = DEFAULT_THRESHOLD_MAX,
) -> np.ndarray:
    """Frozen disordered displacement threshold ``∇P_c`` [Pa/m] (eq:DBM_1).

    Each cell draws independently from the flat distribution on
    ``[∇P_min, ∇P_max]``.

    Parameters
    ----------
    shape : (int, int)
        Grid shape ``(nx, ny)``.
    rng : numpy.random.Generator
        Source of the disorder (fixes it for one experiment).
    minimum, maximum : float
        ``∇P_min`` and ``∇P_max`` [Pa/m]; equal values give a uniform threshold.

    Returns
    -------
    numpy.ndarray, shape ``shape``
    """
    rng = _rng(rng)
    minimum = check_positive("minimum", minimum, allow_zero=True)
    maximum = check_positive("maximum", maximum, allow_zero=True)
    if maximum < minimum:
        raise ValueError(
            f"`maximum` ({maximum} Pa/m) must not be below `minimum` ({minimum} Pa/m)"
        )
    shape = tuple(int(s) for s in shape)
    if len(shape) != 2 or min(shape) < 1:
        raise ValueError(f"`shape` must be two positive sizes (nx, ny), got {shape!r}")
    return minimum + (maximum - minimum) * rng.random(shape)


def mean_interface_speed(gradient, mobility: float, minimum: float, maximum: float):
    """Disorder-averaged interface speed ``⟨v⟩`` [m/s] of appendix A3.

    ``0`` below ``∇P_min``; ``α_B (|∇P| − ∇P_min)² / (2W)`` inside the band
    (eq:DBM_4); ``α_B (|∇P| − (∇P_min + ∇P_max)/2)`` above it (eq:DBM_5).

    Parameters
    ----------
    gradient : array_like
        ``|∇P|`` [Pa/m].
    mobility : float
        ``α_B = h²/μ_B`` [m²/(Pa s)].
    minimum, maximum : float
        ``∇P_min``, ``∇P_max`` [Pa/m].
    """
    g = np.asarray(gradient, dtype=float)
    w = maximum - minimum
    if w <= 0:
        return mobility * np.clip(g - minimum, 0.0, None)
    inside = mobility * np.clip(g - minimum, 0.0, None) ** 2 / (2.0 * w)
    above = mobility * (g - 0.5 * (minimum + maximum))
    return np.where(g > maximum, above, inside)


def interface_cells(channel_mask) -> np.ndarray:
    """Packing cells that the channel can invade next.

    A cell is on the interface when it is not channel and either shares a face with a
    channel cell or lies in the first column (its x face is the inlet, which is at the
    injection pressure like the channel).

    Parameters
    ----------
    channel_mask : array_like of bool, shape (nx, ny)

    Returns
    -------
    numpy.ndarray of bool, shape (nx, ny)
    """
    mask = _mask("channel_mask", channel_mask)
    near = np.zeros_like(mask)
    near[1:, :] |= mask[:-1, :]
    near[:-1, :] |= mask[1:, :]
    near[:, 1:] |= mask[:, :-1]
    near[:, :-1] |= mask[:, 1:]
    near[0, :] = True  # the inlet face
    return near & ~mask


def grid_gradient(pressure, spacing, p_in: float, p_out: float = 0.0,
                  channel_mask=None) -> tuple[np.ndarray, np.ndarray]:
    """Central-difference ``(∂P/∂x, ∂P/∂y)`` [Pa/m] on the cell-centred grid.

    Boundary values sit on the cell faces, as in the pressure model: ``p_in`` on the
    inlet face, ``p_out`` on the outlet face (ghost ``2 v − P``), and zero flux on
    the side walls (mirror ghost). Channel cells, when given, are set to ``p_in``
    first, so a packing cell next to the channel feels the full drop from the
    injection pressure.

    Parameters
    ----------
    pressure : array_like, shape (nx, ny)
        Pore overpressure [Pa].
    spacing : float or (float, float)
        Grid spacing [m].
    p_in, p_out : float
        Pressures on the inlet and outlet faces [Pa].
    channel_mask : array_like of bool, optional

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
    """
    dx, dy = _spacings(spacing)
    p = np.array(getattr(pressure, "data", pressure), dtype=float)
    if p.ndim != 2:
        raise ValueError(f"`pressure` must be 2-D [x, y], got shape {p.shape}")
    if channel_mask is not None:
        p[_mask("channel_mask", channel_mask, p.shape)] = p_in
    pad = np.empty((p.shape[0] + 2, p.shape[1] + 2))
    pad[1:-1, 1:-1] = p
    pad[0, 1:-1] = 2.0 * p_in - p[0]
    pad[-1, 1:-1] = 2.0 * p_out - p[-1]
    pad[:, 0] = pad[:, 1]
    pad[:, -1] = pad[:, -2]
    gx = (pad[2:, 1:-1] - pad[:-2, 1:-1]) / (2.0 * dx)
    gy = (pad[1:-1, 2:] - pad[1:-1, :-2]) / (2.0 * dy)
    return gx, gy


def interface_speed(pressure, channel_mask, threshold, spacing, p_in: float, *,
                    mobility: float, p_out: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """A3 interface speed ``v = α_B (|∇P| − ∇P_c)₊`` [m/s] on the interface cells.

    Parameters
    ----------
    pressure : array_like, shape (nx, ny)
        Pore overpressure [Pa].
    channel_mask : array_like of bool, shape (nx, ny)
    threshold : float or array_like
        ``∇P_c`` [Pa/m].
    spacing : float or (float, float)
        Grid spacing [m].
    p_in : float
        Injection overpressure [Pa].
    mobility : float
        ``α_B = h²/μ_B`` [m²/(Pa s)].
    p_out : float
        Outlet overpressure [Pa].

    Returns
    -------
    speed : numpy.ndarray
        Zero off the interface [m/s].
    gradient : numpy.ndarray
        ``|∇P|`` [Pa/m] everywhere (channel at ``p_in``).
    """
    mask = _mask("channel_mask", channel_mask)
    mobility = check_positive("mobility", mobility, allow_zero=True)
    thr = np.broadcast_to(np.asarray(threshold, dtype=float), mask.shape)
    if not np.all(np.isfinite(thr)) or np.any(thr < 0):
        raise ValueError("`threshold` must be finite and non-negative [Pa/m]")
    gx, gy = grid_gradient(pressure, spacing, p_in, p_out, mask)
    grad = np.hypot(gx, gy)
    speed = mobility * np.clip(grad - thr, 0.0, None)
    speed[~interface_cells(mask)] = 0.0
    return speed, grad


@dataclass(frozen=True)
class GrowthStep:
    """One frame of interface growth.

    Attributes
    ----------
    mask : numpy.ndarray of bool
        Channel after the frame.
    fill : numpy.ndarray
        Invaded fraction of every packing cell after the frame (0 in the channel).
    substeps : int
        Sub-steps the frame was cut into.
    invaded_speed : numpy.ndarray
        Interface speed [m/s] each cell had in the sub-step that completed it
        (NaN where nothing was invaded), for measuring the growth law.
    invaded_gradient : numpy.ndarray
        ``|∇P|`` [Pa/m] at that moment (NaN where nothing was invaded).
    """

    mask: np.ndarray
    fill: np.ndarray
    substeps: int
    invaded_speed: np.ndarray
    invaded_gradient: np.ndarray


def advance_interface(
    channel_mask,
    fill,
    pressure,
    threshold,
    spacing,
    p_in: float,
    dt: float,
    *,
    mobility: float,
    blocked=None,
    p_out: float = 0.0,
    max_substeps: int = 64,
) -> GrowthStep:
    """Advance the interface for one frame of length ``dt`` [s] with the A3 law.

    Every interface cell gains ``v Δt_sub / Δx`` of invaded fraction per sub-step; a
    cell whose fraction reaches 1 becomes channel (any excess is dropped: a cell is the
    smallest unit of channel). Sub-steps are short enough that the fastest cell gains
    at most one cell per sub-step, and the gradient is re-evaluated after each with
    the newly invaded cells at ``p_in``.

    Parameters
    ----------
    channel_mask : array_like of bool, shape (nx, ny)
    fill : array_like, shape (nx, ny)
        Invaded fraction in [0, 1) of each packing cell (kept between frames).
    pressure : array_like, shape (nx, ny)
        Pore overpressure at the start of the frame [Pa].
    threshold : float or array_like
        ``∇P_c`` [Pa/m].
    spacing : float or (float, float)
        Grid spacing [m].
    p_in : float
        Injection overpressure [Pa].
    dt : float
        Frame time [s].
    mobility : float
        ``α_B`` [m²/(Pa s)].
    blocked : array_like of bool, optional
        Cells that may not be invaded in this frame (e.g. their beads have nowhere
        to go because the packing they would enter is jammed); their speed is zero.
    p_out : float
        Outlet overpressure [Pa].
    max_substeps : int
        Upper bound on the sub-steps of one frame.

    Returns
    -------
    GrowthStep
    """
    dx, dy = _spacings(spacing)
    dt = check_positive("dt", dt)
    mask = _mask("channel_mask", channel_mask).copy()
    f = np.array(fill, dtype=float)
    if f.shape != mask.shape:
        raise ValueError(f"`fill` must have the mask's shape {mask.shape}, got {f.shape}")
    p = np.array(getattr(pressure, "data", pressure), dtype=float)
    stop = np.zeros(mask.shape, bool) if blocked is None else _mask("blocked", blocked, mask.shape)
    h = min(dx, dy)
    inv_speed = np.full(mask.shape, np.nan)
    inv_grad = np.full(mask.shape, np.nan)
    t_left = dt
    n = 0
    while t_left > 1e-15 * dt and n < max_substeps:
        speed, grad = interface_speed(p, mask, threshold, (dx, dy), p_in,
                                      mobility=mobility, p_out=p_out)
        speed[stop] = 0.0
        vmax = float(speed.max(initial=0.0))
        if vmax <= 0.0:
            break
        # the remaining time, or the time for the fastest cell to cross one cell
        step = min(t_left, h / vmax)
        if n == max_substeps - 1:
            step = t_left
        f += speed * step / h
        done = f >= 1.0
        if done.any():
            inv_speed[done] = speed[done]
            inv_grad[done] = grad[done]
            mask |= done
            f[done] = 0.0
            p[done] = p_in
        t_left -= step
        n += 1
    f[mask] = 0.0
    return GrowthStep(mask, f, n, inv_speed, inv_grad)


def inlet_connected(channel_mask) -> bool:
    """True when every channel cell is face-connected to the inlet column.

    Used to check the growth rule; the inlet face counts as channel, so a component
    qualifies when it contains a cell of the first column.
    """
    from scipy.ndimage import label

    mask = _mask("channel_mask", channel_mask)
    labels, n = label(mask)  # 4-connectivity, like the growth rule
    if n == 0:
        return True
    touching = np.unique(labels[0][labels[0] > 0])
    return touching.size == n
