r"""Channel growth of the virtual experiment: a thresholded dielectric breakdown model.

The air channel advances into the packing where the pore-pressure gradient at its
interface beats the local displacement threshold of the beads. Following the paper's
appendix A3 (eq:DBM_1 … eq:DBM_7), the threshold :math:`\nabla P_c` is a frozen random
field drawn once per experiment from a flat distribution of width ``W``
(eq:DBM_1), and an interface cell is invaded with probability

.. math::

    p_i \propto \left(|\nabla P|_i - \nabla P_{c,i}\right)_+^{\eta},

so ``η = 1`` is DLA-like growth (eq:DBM_7) and ``η = 2`` the paper's
moderate-pressure, disorder-dominated regime (eq:DBM_6). Cells whose gradient is below
their threshold never grow, which is the Bingham cut-off of eq:Bingham.

This is a sane forward model, not a calibrated one: it produces channels whose truth is
known so that the image analysis can be checked end to end. The growth happens on the
pressure grid, one grid cell being the smallest unit of channel.

Conventions: masks are boolean arrays in py-pde's ``[x, y]`` layout (True = channel);
the inlet face ``x = 0`` holds the injection pressure and counts as channel, so the
cells of the first column are always on the interface, and every cell added is either
in that column or shares a face with the channel. The channel therefore stays
connected to the inlet and only grows.
"""

from __future__ import annotations

import numpy as np

from ..validation import check_bool_array, check_positive
from ..analysis.profiles import gradient_magnitude

__all__ = [
    "threshold_field",
    "interface_cells",
    "growth_drive",
    "growth_probabilities",
    "grow_channel",
    "growth_step",
    "inlet_connected",
]

#: paper: ∇P_c is 10–15 kPa/cm early in the injection (Fig. frontD); 1 kPa/cm = 1e5 Pa/m
DEFAULT_THRESHOLD_MEAN = 1.25e6
DEFAULT_THRESHOLD_WIDTH = 0.5e6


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


def threshold_field(
    shape: tuple[int, int],
    rng: np.random.Generator,
    *,
    mean: float = DEFAULT_THRESHOLD_MEAN,
    width: float = DEFAULT_THRESHOLD_WIDTH,
) -> np.ndarray:
    """Frozen disordered displacement threshold ``∇P_c`` [Pa/m] (eq:DBM_1).

    Each cell draws independently from the flat distribution on
    ``[mean − width/2, mean + width/2]``; ``∇P_min`` and ``∇P_max`` of the paper are
    the two ends.

    Parameters
    ----------
    shape : (int, int)
        Grid shape ``(nx, ny)``.
    rng : numpy.random.Generator
        Source of the disorder (fixes it for one experiment).
    mean : float
        Mean threshold [Pa/m] (default 1.25e6 Pa/m = 12.5 kPa/cm, the paper's early
        value).
    width : float
        Width ``W = ∇P_max − ∇P_min`` [Pa/m]; 0 gives a uniform threshold.

    Returns
    -------
    numpy.ndarray, shape ``shape``
    """
    rng = _rng(rng)
    mean = check_positive("mean", mean, allow_zero=True)
    width = check_positive("width", width, allow_zero=True)
    if width > 2.0 * mean:
        raise ValueError(
            f"`width` ({width} Pa/m) must be at most twice `mean` ({mean} Pa/m) so that "
            "the lowest threshold ∇P_min = mean − width/2 is not negative"
        )
    shape = tuple(int(s) for s in shape)
    if len(shape) != 2 or min(shape) < 1:
        raise ValueError(f"`shape` must be two positive sizes (nx, ny), got {shape!r}")
    return mean + width * (rng.random(shape) - 0.5)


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


def growth_drive(
    pressure,
    channel_mask,
    threshold,
    spacing,
    p_in: float,
    p_out: float = 0.0,
) -> np.ndarray:
    """Excess gradient ``(|∇P| − ∇P_c)₊`` [Pa/m] on the interface, zero elsewhere.

    The gradient is the central difference of
    :func:`~pde_granular.analysis.profiles.gradient_magnitude` with the channel cells
    held at ``p_in`` (whatever ``pressure`` holds there), so a
    cell next to the channel feels the full drop from the injection pressure.

    Parameters
    ----------
    pressure : array_like or ScalarField, shape (nx, ny)
        Pore overpressure [Pa].
    channel_mask : array_like of bool, shape (nx, ny)
    threshold : float or array_like
        Displacement threshold ``∇P_c`` [Pa/m], e.g. from :func:`threshold_field`.
    spacing : float or (float, float)
        Grid spacing [m].
    p_in, p_out : float
        Pressures on the inlet and outlet faces [Pa].

    Returns
    -------
    numpy.ndarray, shape (nx, ny)
    """
    p = np.array(getattr(pressure, "data", pressure), dtype=float)
    mask = _mask("channel_mask", channel_mask, p.shape)
    thr = np.broadcast_to(np.asarray(threshold, dtype=float), p.shape)
    if not np.all(np.isfinite(thr)) or np.any(thr < 0):
        raise ValueError("`threshold` must be finite and non-negative [Pa/m]")
    p[mask] = p_in
    grad = gradient_magnitude(p, spacing, p_in, p_out)
    drive = np.clip(grad - thr, 0.0, None)
    drive[~interface_cells(mask)] = 0.0
    return drive


def growth_probabilities(drive, eta: float) -> np.ndarray:
    """Invasion probability ``∝ drive^η`` (eq:DBM_6 for η = 2), summing to one.

    Cells with zero drive get probability zero for every ``η > 0``. Returns an all-zero
    array when no cell has a positive drive.
    """
    d = np.asarray(drive, dtype=float)
    eta = check_positive("eta", eta)
    if np.any(d < 0) or not np.all(np.isfinite(d)):
        raise ValueError("`drive` must be finite and non-negative")
    # normalise before the power so large gradients and large η cannot overflow
    top = d.max(initial=0.0)
    if top <= 0:
        return np.zeros_like(d)
    w = np.power(d / top, eta)
    return w / w.sum()


def grow_channel(
    channel_mask,
    drive,
    n_cells: int,
    rng: np.random.Generator,
    *,
    eta: float = 2.0,
) -> np.ndarray:
    """Add up to ``n_cells`` interface cells, drawn without replacement ∝ drive^η.

    Parameters
    ----------
    channel_mask : array_like of bool, shape (nx, ny)
        Current channel.
    drive : array_like, shape (nx, ny)
        Excess gradient from :func:`growth_drive` (only its interface values are used).
    n_cells : int
        Number of cells to add; fewer are added when fewer cells are above threshold.
    rng : numpy.random.Generator
    eta : float
        Exponent η of the dielectric breakdown model.

    Returns
    -------
    numpy.ndarray of bool
        The new channel (a copy; it contains the old one).
    """
    rng = _rng(rng)
    mask = _mask("channel_mask", channel_mask)
    d = np.asarray(drive, dtype=float)
    if d.shape != mask.shape:
        raise ValueError(f"`drive` must have the mask's shape {mask.shape}, got {d.shape}")
    if int(n_cells) != n_cells or n_cells < 0:
        raise ValueError(f"`n_cells` must be a non-negative integer, got {n_cells!r}")
    d = np.where(interface_cells(mask), d, 0.0)
    p = growth_probabilities(d, eta).ravel()
    candidates = np.flatnonzero(p > 0)
    n = min(int(n_cells), candidates.size)
    new = mask.copy()
    if n == 0:
        return new
    chosen = rng.choice(candidates, size=n, replace=False, p=p[candidates] / p[candidates].sum())
    new.ravel()[chosen] = True
    return new


def growth_step(
    channel_mask,
    pressure,
    threshold,
    spacing,
    p_in: float,
    rng: np.random.Generator,
    *,
    rate: float,
    eta: float = 2.0,
    p_out: float = 0.0,
) -> np.ndarray:
    """One frame of channel growth driven by the pressure field.

    The number of cells added is Poisson distributed with mean ``rate`` (then capped by
    the number of interface cells above threshold), so the growth speed is set by one
    parameter while the *where* follows the dielectric breakdown rule.

    Parameters
    ----------
    channel_mask : array_like of bool, shape (nx, ny)
    pressure : array_like or ScalarField
        Pore overpressure at the end of the frame [Pa].
    threshold : float or array_like
        ``∇P_c`` [Pa/m].
    spacing : float or (float, float)
        Grid spacing [m].
    p_in : float
        Injection overpressure [Pa].
    rng : numpy.random.Generator
    rate : float
        Mean number of cells added per frame.
    eta : float
        DBM exponent η (1: DLA-like, 2: the paper's moderate-pressure regime).
    p_out : float
        Outlet overpressure [Pa].

    Returns
    -------
    numpy.ndarray of bool
        The grown channel.
    """
    rng = _rng(rng)
    rate = check_positive("rate", rate, allow_zero=True)
    drive = growth_drive(pressure, channel_mask, threshold, spacing, p_in, p_out)
    n = int(rng.poisson(rate)) if rate > 0 else 0
    return grow_channel(channel_mask, drive, n, rng, eta=eta)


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
