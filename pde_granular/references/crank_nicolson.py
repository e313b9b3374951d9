r"""The paper's Crank–Nicolson pressure reference (paper eq:C-N).

The pore pressure of a rigid medium, ``∂P/∂t = D ∇²P`` (eq:Diffusion), is advanced
frame by frame: for every camera frame the channel mask and the diffusivity of that
frame are applied, the pressure inside the channel is set to ``p_in`` and the field
diffuses for one frame interval (1 ms in the paper) with Crank–Nicolson steps

.. math::

    \Bigl(I - \tfrac{Δt}{2} A\Bigr) P^{n+1} = \Bigl(I + \tfrac{Δt}{2} A\Bigr) P^n + Δt\, b,

where ``(A, b)`` is the finite-volume operator of :func:`pde_granular.operators.laplacian_system`
(same grid, faces and mask convention as ``PorePressurePDE``: ``p_in`` on the
channel edge, by default the faces of the channel cells, eq:channeledge). On square cells with
scalar D this is exactly the paper's eq:C-N with ``α = D Δt / Δx²``. The pressure at
the end of a frame is the initial field of the next one (the paper's quasi-static
sequence).

Ringing and Rannacher start-up
------------------------------
Crank–Nicolson is A-stable but not L-stable: a mode with ``λ Δt/2 > 1`` is multiplied
by a negative factor ``(1 − λΔt/2)/(1 + λΔt/2)`` each step, so a discontinuity (the
inlet switched on at t = 0, a new channel cell set to ``p_in``) makes the field
oscillate from step to step. With ``α_x = DΔt/Δx²`` and ``α_y = DΔt/Δy²`` the
explicit half ``I + Δt/2 A`` has the diagonal ``1 − α_x − α_y`` in the interior and
``1 − 1.5 α_x − α_y`` in the cells touching a Dirichlet face (the face's doubled
coupling); it is a non-negative matrix, and the step monotone, only when both are
≥ 0, i.e. ``α ≤ 0.4`` on square cells. Hence

* ``α ≤ 0.4`` (square cells): the scheme is monotone, ``0 ≤ P ≤ p_in`` holds for
  any initial field in that range;
* ``α = 1/2`` (the paper): for the paper's sequence (P = 0 at t = 0, inlet switched
  on, channel cells set to ``p_in`` as the channel grows) the field stays in
  ``[0, p_in]`` and rises monotonically in time at every step (checked in
  ``tests/references/test_references.py``); the highest x-mode is annihilated in one step and
  the higher 2-D modes are multiplied by at least −1/3 per step. For a rough initial
  field, however, the negative diagonal at the face cells shows: a random 0/1 field
  over- and undershoots by a few per cent of ``p_in`` in the first step;
* ``α ≥ 1``: the paper's sequence itself rings. Measured on a 30 × 20 grid: at α = 1
  single cells fall by 8 % of ``p_in`` from one step to the next; at α = 2, 5 and 50
  the field overshoots ``p_in`` by 11 %, 40 % and 78 %, and the oscillation dies out
  only slowly when α ≫ 1.

``rannacher_steps = m > 0`` replaces the first ``m`` Crank–Nicolson steps after t = 0
and after every mask change by ``2m`` backward-Euler half steps
``(I − Δt/2 A) P^{n+½} = P^n + Δt/2 b``. They use the same factorised matrix, are
monotone for every α (the matrix is an M-matrix), damp the high modes strongly and
keep second-order accuracy overall (Rannacher 1984). With one such step the same
α = 2 … 50 runs stay in ``[0, p_in]`` and the step-to-step decrease shrinks below
0.4 % of ``p_in``. ``0`` is the paper's plain scheme. A change of D alone (same mask)
introduces no discontinuity and does not trigger the start-up steps.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..validation import check_positive
from ..geometry import HeleShawCell
from ..operators import laplacian_system

__all__ = ["crank_nicolson_reference", "iter_crank_nicolson", "crank_nicolson_steps"]


def crank_nicolson_steps(
    frame_interval: float, diffusivity: float, spacing: float, alpha: float = 0.5
) -> tuple[int, float]:
    """Number of steps per frame and the step Δt [s] for a target ``α = D Δt / Δx²``.

    The step is shortened so that a whole number of steps fills the frame exactly,
    i.e. the effective α never exceeds the requested one (up to 1e-9 relative, so
    that the paper's 1 ms / 6.25 µs = 160 is not pushed to 161 by round-off).

    Parameters
    ----------
    frame_interval : float
        Duration of one frame [s].
    diffusivity : float
        D [m²/s].
    spacing : float
        Δx [m]; the smaller grid spacing for non-square cells.
    alpha : float
        Target ``D Δt / Δx²``.

    Returns
    -------
    n_steps : int
    dt : float
        ``frame_interval / n_steps`` [s].
    """
    frame_interval = check_positive("frame_interval", frame_interval)
    diffusivity = check_positive("diffusivity", diffusivity)
    spacing = check_positive("spacing", spacing)
    alpha = check_positive("alpha", alpha)
    dt_target = alpha * spacing**2 / diffusivity
    n_steps = max(1, math.ceil(frame_interval / dt_target * (1.0 - 1e-9)))
    return n_steps, frame_interval / n_steps


def _check_masks(masks, shape: tuple[int, int]) -> np.ndarray:
    try:
        arr = np.asarray(masks)
    except ValueError as exc:  # ragged list of masks
        raise ValueError(
            f"`masks` must be a sequence of boolean arrays of the grid shape {shape}: {exc}"
        ) from None
    if arr.dtype != np.bool_:
        raise TypeError(
            "`masks` must be boolean (True = channel), one [x, y] mask per frame; "
            f"got dtype {arr.dtype}"
        )
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[1:] != tuple(shape) or arr.shape[0] == 0:
        raise ValueError(
            f"`masks` must have shape (n_frames, {shape[0]}, {shape[1]}) (one [x, y] "
            f"grid mask per frame), got {arr.shape}"
        )
    return arr


def _check_diffusivities(diffusivity, n_frames: int) -> np.ndarray:
    if np.ndim(diffusivity) == 0:
        values = np.full(n_frames, check_positive("diffusivity", diffusivity))
        return values
    try:
        values = np.asarray(diffusivity, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(
            f"`diffusivity` must be a number or a sequence of numbers [m²/s], "
            f"got {type(diffusivity).__name__}"
        ) from None
    if values.ndim != 1 or values.size != n_frames:
        raise ValueError(
            "`diffusivity` must be a scalar or a sequence with one value per frame "
            f"({n_frames} frames), got shape {values.shape}"
        )
    bad = ~np.isfinite(values) | (values <= 0)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"`diffusivity` must be finite and positive in every frame, "
            f"got {values[k]} in frame {k}"
        )
    return values


def iter_crank_nicolson(
    cell: HeleShawCell,
    p_in: float,
    diffusivity,
    masks,
    frame_interval: float,
    alpha: float = 0.5,
    initial=None,
    *,
    rannacher_steps: int = 0,
    edge_fractions=None,
) -> Iterator[np.ndarray]:
    """Yield the pressure [Pa] at the end of each frame, one ``(nx, ny)`` array at a time.

    Same arguments and scheme as :func:`crank_nicolson_reference`, for sequences
    too long to hold in memory (each yielded array is a fresh copy).
    """
    if not isinstance(cell, HeleShawCell):
        raise TypeError(f"`cell` must be a HeleShawCell, got {type(cell).__name__}")
    shape = cell.shape
    p_in = check_positive("p_in", p_in)
    frame_interval = check_positive("frame_interval", frame_interval)
    alpha = check_positive("alpha", alpha)
    masks = _check_masks(masks, shape)
    n_frames = masks.shape[0]
    d_frames = _check_diffusivities(diffusivity, n_frames)
    is_int = isinstance(rannacher_steps, (int, np.integer))
    if isinstance(rannacher_steps, bool) or not is_int:
        raise TypeError(f"`rannacher_steps` must be an integer, got {rannacher_steps!r}")
    if rannacher_steps < 0:
        raise ValueError(f"`rannacher_steps` must be >= 0, got {rannacher_steps}")
    if initial is None:
        pressure = np.zeros(shape[0] * shape[1])
    else:
        init = np.asarray(initial, dtype=float)
        if init.shape != tuple(shape):
            raise ValueError(
                f"`initial` must have the grid shape {tuple(shape)}, got {init.shape}"
            )
        if not np.all(np.isfinite(init)):
            raise ValueError("`initial` contains NaN or infinite values")
        pressure = init.ravel().copy()

    if edge_fractions is not None and np.ndim(edge_fractions) == 4:
        if np.shape(edge_fractions)[0] != n_frames:
            raise ValueError(
                f"`edge_fractions` has {np.shape(edge_fractions)[0]} frames but `masks` "
                f"{n_frames}; give one (4, nx, ny) array per frame, or one for all")
        edges = list(edge_fractions)
    else:
        edges = [edge_fractions] * n_frames
    return _iterate(
        cell, p_in, d_frames, masks, frame_interval, alpha, pressure, rannacher_steps, edges
    )


def _iterate(cell, p_in, d_frames, masks, frame_interval, alpha, pressure, rannacher_steps,
             edges):
    n = pressure.size
    identity = sp.identity(n, format="csr")
    spacing = min(cell.spacings)
    prev_mask = None
    prev_d = None
    for k in range(masks.shape[0]):
        mask = masks[k]
        d = float(d_frames[k])
        mask_changed = prev_mask is None or not np.array_equal(mask, prev_mask)
        if edges[k] is not None and k > 0 and edges[k] is not edges[k - 1]:
            mask_changed = mask_changed or not np.array_equal(edges[k], edges[k - 1])
        if mask_changed or d != prev_d:
            n_steps, dt = crank_nicolson_steps(frame_interval, d, spacing, alpha)
            a_mat, b_vec = laplacian_system(cell, mask, d, p_in, 0.0,
                                            edge_fractions=edges[k])
            implicit = (identity - (0.5 * dt) * a_mat).tocsc()
            explicit = (identity + (0.5 * dt) * a_mat).tocsr()
            # the implicit matrix is symmetric positive definite (an M-matrix), so
            # no pivoting is needed and a symmetric ordering gives the least fill
            lu = spla.splu(
                implicit,
                permc_spec="MMD_AT_PLUS_A",
                diag_pivot_thresh=0.0,
                options={"SymmetricMode": True},
            )
            source = dt * b_vec
            half_source = 0.5 * source
        flat_mask = mask.ravel()
        pressure[flat_mask] = p_in
        n_start = min(rannacher_steps, n_steps) if mask_changed else 0
        for _ in range(2 * n_start):
            pressure = lu.solve(pressure + half_source)
        for _ in range(n_steps - n_start):
            pressure = lu.solve(explicit @ pressure + source)
        # masked rows of A are empty, so the channel stays at p_in; re-set it to
        # remove the round-off of the triangular solves
        pressure[flat_mask] = p_in
        prev_mask, prev_d = mask, d
        yield pressure.reshape(cell.shape).copy()


def crank_nicolson_reference(
    cell: HeleShawCell,
    p_in: float,
    diffusivity,
    masks,
    frame_interval: float,
    alpha: float = 0.5,
    initial=None,
    *,
    progress: bool = False,
    rannacher_steps: int = 0,
    edge_fractions=None,
) -> np.ndarray:
    """Pressure of a rigid medium by the paper's Crank–Nicolson scheme (eq:C-N).

    For each frame ``k`` the channel mask ``masks[k]`` and the diffusivity of that
    frame are applied, the pressure inside the mask is set to ``p_in``, and the field
    diffuses for ``frame_interval`` with Crank–Nicolson steps of
    ``Δt = α Δx² / D`` (Δx the smaller spacing), shortened so that a whole number of
    steps fills the frame (see :func:`crank_nicolson_steps`). ``I − Δt/2 A`` is
    factorised once (sparse LU) and reused for every step until the mask or D
    changes. Boundary convention: ``p_in`` on the face x = 0 and on the channel edge
    (the faces of the channel cells, or where ``edge_fractions`` puts it:
    eq:channeledge), 0 on the face x = length, no flux across y = 0 and y = width.

    Parameters
    ----------
    cell : HeleShawCell
        Grid and geometry.
    p_in : float
        Inlet overpressure [Pa], positive.
    diffusivity : float or sequence of float
        D [m²/s]: one value, or one per frame (paper: from the porosity of eq:porosity
        via eq:diffconst).
    masks : array_like of bool, shape (n_frames, nx, ny)
        Channel mask of each frame in py-pde's ``[x, y]`` layout (map images with
        :meth:`HeleShawCell.mask_from_image`). A single ``(nx, ny)`` mask means one frame.
    frame_interval : float
        Duration of each frame [s] (paper: 1e-3).
    alpha : float
        Target ``D Δt / Δx²`` (paper: 1/2).
    initial : array_like, shape (nx, ny), optional
        Pressure at the start of the first frame [Pa]; zero by default.
    progress : bool
        Show a progress bar over the frames.
    rannacher_steps : int
        Number of Crank–Nicolson steps replaced by two backward-Euler half steps each
        at t = 0 and after every mask change; removes the ringing described in the
        module docstring. ``0`` (default) is the paper's plain scheme.
    edge_fractions : array_like, shape (4, nx, ny) or (n_frames, 4, nx, ny), optional
        θ of eq:channeledge for all frames or per frame (see
        :meth:`PorePressurePDE.set_channel_mask`); default 1/2, the channel cells' faces.

    Returns
    -------
    numpy.ndarray, shape (n_frames, nx, ny)
        Pressure [Pa] at the end of each frame.

    Examples
    --------
    >>> cell = HeleShawCell(length=0.02, width=0.01, spacing=2e-3)
    >>> masks = np.zeros((2,) + cell.shape, dtype=bool)
    >>> p = crank_nicolson_reference(cell, 1e5, 0.32, masks, 1e-3)
    >>> p.shape
    (2, 10, 5)
    """
    frames = iter_crank_nicolson(
        cell, p_in, diffusivity, masks, frame_interval, alpha, initial,
        rannacher_steps=rannacher_steps, edge_fractions=edge_fractions,
    )
    n_frames = _check_masks(masks, cell.shape).shape[0]
    out = np.empty((n_frames,) + tuple(cell.shape))
    if progress:
        from tqdm.auto import tqdm

        frames = tqdm(frames, total=n_frames, desc="Crank–Nicolson", unit="frame")
    for k, field in enumerate(frames):
        out[k] = field
    return out
