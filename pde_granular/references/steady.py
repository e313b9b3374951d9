r"""Steady pore pressure: the Laplace field of the paper (eq:LP) and its Jacobi relaxation.

:func:`steady_pressure` solves the discrete Laplace equation ``A P = −b`` exactly
(to round-off) with a sparse direct factorisation or algebraic multigrid, using the
operator of :func:`pde_granular.operators.laplacian_system`: ``p_in`` on the face
``x = 0`` and on the channel edge (eq:channeledge), ``p_out`` (0) on the face
``x = length``, no flux across ``y = 0`` and ``y = width``.

:func:`jacobi_relaxation` is the paper's own procedure, kept as a reference: Jacobi
sweeps (eq:relax) from a zero field until the mean absolute update falls below
``p_in · tolerance`` (eq:convergence). That stopping rule measures the *update*, not
the error; on the paper's 350 × 160 grid the error left behind is several hundred
times the tolerance (see the function's notes).
"""

from __future__ import annotations

import math
import warnings

import numba
import numpy as np
import pde
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.sparse.csgraph import connected_components

from ..validation import check_bool_array, check_positive
from ..geometry import HeleShawCell
from ..operators import laplacian_system

__all__ = ["steady_pressure", "jacobi_relaxation"]

_METHODS = ("direct", "amg")


def _check_cell(cell) -> HeleShawCell:
    if not isinstance(cell, HeleShawCell):
        raise TypeError(f"`cell` must be a HeleShawCell, got {type(cell).__name__}")
    return cell


def _check_mask(channel_mask, shape) -> np.ndarray:
    if channel_mask is None:
        return np.zeros(shape, dtype=bool)
    return check_bool_array("channel_mask", channel_mask, shape)


def steady_pressure(
    cell: HeleShawCell,
    p_in: float,
    channel_mask=None,
    *,
    method: str = "direct",
    diffusivity=None,
    p_out: float = 0.0,
    tolerance: float = 1e-14,
    edge_fractions=None,
) -> pde.ScalarField:
    r"""Steady pressure field, the solution of Laplace's equation (paper eq:LP).

    Solves ``∇·(D ∇P) = 0`` (``∇²P = 0`` for uniform D) discretised as ``A P = −b``
    with the finite-volume operator of :func:`~pde_granular.operators.laplacian_system`.
    Without a channel the exact discrete (and continuous) solution is the linear
    profile ``P = p_in (1 − x/L)``.

    Parameters
    ----------
    cell : HeleShawCell
        Grid and geometry.
    p_in : float
        Inlet and channel overpressure [Pa], positive.
    channel_mask : array_like of bool, shape (nx, ny), optional
        True inside the air channel, where ``P = p_in``.
    method : {"direct", "amg"}
        ``"direct"``: sparse LU factorisation (exact to round-off).
        ``"amg"``: classical (Ruge–Stüben) algebraic multigrid from pyamg as a
        preconditioner of conjugate gradients, to a relative residual of
        ``tolerance``; its cost grows linearly with the number of cells, that of the
        sparse LU faster.
    diffusivity : float or array_like, shape (nx, ny), optional
        D [m²/s] for a heterogeneous medium (harmonic mean on faces); its overall
        scale does not matter. ``None`` means uniform (eq:LP).
    p_out : float
        Outlet pressure [Pa].
    tolerance : float
        Relative residual ``‖A P + b‖ / ‖b‖`` required of ``"amg"``.
    edge_fractions : float or array_like, shape (4, nx, ny), optional
        Where the channel edge lies between free and channel cell centres
        (eq:channeledge); default 1/2, the channel cells' faces, as ``PorePressurePDE``.

    Returns
    -------
    pde.ScalarField
        Pressure [Pa] on ``cell.grid``, labelled ``"pressure"``.

    Raises
    ------
    ValueError
        If part of the medium is cut off from every boundary by zero diffusivity, so
        that its steady pressure is undetermined.

    Examples
    --------
    Without a channel the field is the linear profile between the faces:

    >>> cell = HeleShawCell(length=0.1, width=0.02, spacing=0.01)
    >>> steady_pressure(cell, 1e5).data[:4, 0].round(6)
    array([95000., 85000., 75000., 65000.])
    """
    cell = _check_cell(cell)
    p_in = check_positive("p_in", p_in)
    shape = cell.shape
    mask = _check_mask(channel_mask, shape)
    if method not in _METHODS:
        raise ValueError(f"`method` must be one of {_METHODS}, got {method!r}")
    tolerance = check_positive("tolerance", tolerance)
    d = 1.0 if diffusivity is None else diffusivity
    a_mat, b_vec = laplacian_system(cell, mask, d, p_in, p_out, edge_fractions=edge_fractions)
    flat_mask = mask.ravel()
    # −A is symmetric positive semi-definite on the free cells; identity rows for the
    # channel cells (their columns are already empty) keep the system SPD
    _check_determined(a_mat, flat_mask)
    system = (-a_mat + sp.diags(flat_mask.astype(float))).tocsr()
    rhs = np.where(flat_mask, p_in, b_vec)

    if method == "direct":
        try:
            lu = spla.splu(
                system.tocsc(),
                permc_spec="MMD_AT_PLUS_A",
                diag_pivot_thresh=0.0,
                options={"SymmetricMode": True},
            )
        except RuntimeError as exc:
            raise ValueError(
                "the steady pressure is undetermined: part of the medium is isolated "
                f"from every boundary by zero `diffusivity` ({exc})"
            ) from None
        solution = lu.solve(rhs)
    else:
        import pyamg

        solver = pyamg.ruge_stuben_solver(system)
        residuals: list[float] = []
        solution = solver.solve(
            rhs, tol=tolerance, accel="cg", maxiter=500, residuals=residuals
        )
        rel = np.linalg.norm(system @ solution - rhs) / np.linalg.norm(rhs)
        if not rel <= 10 * tolerance:
            raise ValueError(
                f"multigrid did not converge (relative residual {rel:.3g} > "
                f"{tolerance:.3g}); part of the medium may be isolated from every "
                "boundary by zero `diffusivity`, or use method='direct'"
            )
    if not np.all(np.isfinite(solution)):
        raise ValueError(
            "the steady pressure is undetermined: part of the medium is isolated from "
            "every boundary by zero `diffusivity`"
        )
    solution[flat_mask] = p_in
    return pde.ScalarField(cell.grid, solution.reshape(shape), label="pressure")


def _check_determined(a_mat: sp.csr_matrix, flat_mask: np.ndarray) -> None:
    """Raise if a connected group of free cells touches no known pressure.

    A row of ``A`` sums to minus the couplings to known values (Dirichlet faces,
    channel cells), so a group of coupled cells is anchored when one of its rows has a
    negative sum. A group without one (walled off by zero diffusivity) has an
    undetermined steady pressure.
    """
    free = ~flat_mask
    sub = a_mat[free][:, free]
    row_sum = np.asarray(a_mat.sum(axis=1)).ravel()[free]
    scale = np.abs(a_mat.diagonal()).max(initial=0.0)
    anchored = row_sum < -1e-12 * scale
    n_groups, labels = connected_components(sub, directed=False)
    touched = np.zeros(n_groups, dtype=bool)
    touched[labels[anchored]] = True
    if not touched.all():
        n_cells = int(np.count_nonzero(~touched[labels]))
        raise ValueError(
            f"the steady pressure is undetermined: {n_cells} cell(s) are isolated from "
            "every boundary and channel by zero `diffusivity`"
        )


@numba.njit(cache=True, fastmath=True)
def _jacobi_kernel(pad, free, p_in, p_out, w_x, w_y, threshold_sum, max_sweeps):
    """Jacobi sweeps on a ghost-padded field until sum |ΔP| < threshold_sum.

    ``pad`` has shape (nx + 2, ny + 2) and holds the current iterate (interior) and
    its ghosts; ``free`` is 1.0 on unknown cells and 0.0 on channel cells, whose
    value stays as stored. Returns (sweeps done, last sum of |ΔP|, final array).
    """
    nx = pad.shape[0] - 2
    ny = pad.shape[1] - 2
    new = pad.copy()
    total = math.inf
    sweeps = 0
    while sweeps < max_sweeps:
        # ghosts of the current iterate: Dirichlet values on the x faces
        # (ghost = 2 p_face − P), mirror on the sealed walls (zero flux)
        for j in range(1, ny + 1):
            pad[0, j] = 2.0 * p_in - pad[1, j]
            pad[nx + 1, j] = 2.0 * p_out - pad[nx, j]
        for i in range(1, nx + 1):
            pad[i, 0] = pad[i, 1]
            pad[i, ny + 1] = pad[i, ny]
        total = 0.0
        for i in range(1, nx + 1):
            for j in range(1, ny + 1):
                old = pad[i, j]
                avg = w_x * (pad[i - 1, j] + pad[i + 1, j]) + w_y * (
                    pad[i, j - 1] + pad[i, j + 1]
                )
                value = old + free[i - 1, j - 1] * (avg - old)
                new[i, j] = value
                total += abs(value - old)
        pad, new = new, pad
        sweeps += 1
        if total < threshold_sum:
            break
    return sweeps, total, pad


def jacobi_relaxation(
    cell: HeleShawCell,
    p_in: float,
    channel_mask=None,
    *,
    tolerance: float = 1e-8,
    max_sweeps: int | None = None,
    initial=None,
) -> tuple[pde.ScalarField, dict]:
    r"""The paper's Jacobi relaxation of the Laplace equation (eq:relax, eq:convergence).

    Every sweep replaces each unknown cell by the mean of its four neighbours of the
    previous sweep (eq:relax),

    .. math::

        P^n_{ij} = \frac{P^{n-1}_{i-1,j} + P^{n-1}_{i+1,j} + P^{n-1}_{i,j-1}
                   + P^{n-1}_{i,j+1}}{4},

    on the grid and boundary convention of :func:`steady_pressure`: neighbours beyond
    the x faces are ghost values ``2 p_face − P^{n-1}`` (``p_in`` at x = 0, 0 at
    x = length), beyond the sealed walls mirror values ``P^{n-1}``, and channel cells
    stay at ``p_in``. That is the paper's channel rule, the value at the channel cells'
    centres: its limit is ``steady_pressure(..., edge_fractions=1.0)`` (θ = 1 of
    eq:channeledge), not the default of :func:`steady_pressure`, which puts ``p_in``
    on the channel cells' faces. Sweeps stop at the first ``n`` with (eq:convergence)

    .. math::

        \frac{1}{I J} \sum_{ij} \left|P^n_{ij} - P^{n-1}_{ij}\right| < p_{in}\cdot
        \text{tolerance},

    the mean taken over all ``I·J = nx·ny`` cells as in the paper (channel cells
    contribute zero). For non-square cells (``Δx ≠ Δy``) the four-point mean becomes
    the weighted mean that solves the same discrete equation,
    ``[Δy² (P_W + P_E) + Δx² (P_S + P_N)] / (2 (Δx² + Δy²))``; square cells give the
    paper's 1/4 weights.

    Parameters
    ----------
    cell : HeleShawCell
        Grid and geometry.
    p_in : float
        Inlet and channel overpressure [Pa], positive.
    channel_mask : array_like of bool, shape (nx, ny), optional
        True inside the air channel.
    tolerance : float
        Relative threshold of eq:convergence (paper: 1e-8).
    max_sweeps : int, optional
        Upper limit of sweeps; default ``100 / g + 10⁴`` with ``g`` the decay rate of
        the slowest mode (see Notes), far beyond what the stopping rule needs
        (``ln(tolerance π² / (4 g)) / ln(1 − g)`` sweeps from a zero field, 3.3e5 on
        the paper's grid at 1e-8). Stopping there issues a warning and
        ``info["converged"]`` is False.
    initial : array_like, shape (nx, ny), optional
        Starting field [Pa]; zero by default (channel cells are set to ``p_in``).

    Returns
    -------
    field : pde.ScalarField
        Relaxed pressure [Pa] on ``cell.grid``.
    info : dict
        ``"sweeps"`` (number of sweeps done), ``"mean_update"`` (final mean absolute
        update [Pa]), ``"converged"`` (bool) and ``"tolerance"``.

    Notes
    -----
    The slowest error mode is ``sin(πx/L)``, uniform across the flow; a sweep
    multiplies it by ``1 − g`` with ``g = 2 w_x (1 − cos(π/nx))`` and
    ``w_x = Δy² / (2 (Δx² + Δy²))``, i.e. ``g ≈ π²/(4 nx²) = 2.0e-5`` on the paper's
    square grid. When its mean update has fallen to ``ε p_in`` its amplitude, the
    remaining maximum error, is ``ε p_in π / (2 g)``: 7.8e-4 p_in on the paper's grid
    at ε = 1e-8, nearly 10⁵ times the threshold. Compare with
    :func:`steady_pressure` to see how far from the solution the paper's rule stops.
    """
    cell = _check_cell(cell)
    p_in = check_positive("p_in", p_in)
    tolerance = check_positive("tolerance", tolerance)
    nx, ny = cell.shape
    mask = _check_mask(channel_mask, (nx, ny))
    dx, dy = cell.spacings
    w_x = dy**2 / (2.0 * (dx**2 + dy**2))
    w_y = dx**2 / (2.0 * (dx**2 + dy**2))
    if max_sweeps is None:
        slowest_decay = 2.0 * w_x * (1.0 - math.cos(math.pi / nx))
        max_sweeps = int(100.0 / slowest_decay) + 10_000
    if isinstance(max_sweeps, bool) or not isinstance(max_sweeps, (int, np.integer)):
        raise TypeError(f"`max_sweeps` must be an integer or None, got {max_sweeps!r}")
    if max_sweeps < 1:
        raise ValueError(f"`max_sweeps` must be at least 1, got {max_sweeps}")
    if initial is None:
        start = np.zeros((nx, ny))
    else:
        start = np.asarray(initial, dtype=float)
        if start.shape != (nx, ny):
            raise ValueError(
                f"`initial` must have the grid shape {(nx, ny)}, got {start.shape}"
            )
        if not np.all(np.isfinite(start)):
            raise ValueError("`initial` contains NaN or infinite values")

    pad = np.zeros((nx + 2, ny + 2))
    pad[1:-1, 1:-1] = np.where(mask, p_in, start)
    free = (~mask).astype(float)
    threshold_sum = p_in * tolerance * nx * ny
    sweeps, total, result = _jacobi_kernel(
        pad, free, p_in, 0.0, w_x, w_y, threshold_sum, int(max_sweeps)
    )
    mean_update = total / (nx * ny)
    converged = bool(total < threshold_sum)
    if not converged:
        warnings.warn(
            f"Jacobi relaxation stopped after `max_sweeps` = {sweeps} sweeps with mean "
            f"update {mean_update:.3g} Pa > p_in·tolerance = {p_in * tolerance:.3g} Pa",
            RuntimeWarning,
            stacklevel=2,
        )
    field = pde.ScalarField(cell.grid, result[1:-1, 1:-1].copy(), label="pressure")
    info = {
        "sweeps": int(sweeps),
        "mean_update": float(mean_update),
        "converged": converged,
        "tolerance": tolerance,
    }
    return field, info
