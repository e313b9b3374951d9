r"""Finite-volume diffusion operator of the Hele-Shaw cell as a sparse matrix.

The pore pressure obeys ``∂P/∂t = ∇·(D ∇P)`` (paper eq:Diffusion, with a
spatially varying D allowed). On the cell-centred grid of
:class:`~pde_granular.geometry.HeleShawCell` its 5-point finite-volume
discretisation is the affine map

.. math::

    \frac{dP}{dt} = A P + b,

where ``P`` is the field flattened in C order of py-pde's ``[x, y]`` data
(``index = i * ny + j``). ``A`` carries the couplings between unknown cells and
``b`` the known values: the Dirichlet pressures on the x faces and the pressure
``p_in`` of cells inside the channel mask.

Boundary and mask convention (the same as :mod:`pde_granular.geometry` and py-pde):

* ``x = 0`` face: ``P = p_in``; ``x = length`` face: ``P = p_out``. The value sits on
  the face, half a cell from the first cell centre, i.e. a ghost value
  ``2 p_face − P`` (py-pde's ``{"value": v}``).
* ``y = 0`` and ``y = width``: zero flux (ghost value ``P``).
* Cells inside ``channel_mask`` are not unknowns: they are held at ``p_in``. Their rows
  of ``A`` and ``b`` are zero (so ``dP/dt = 0`` there) and they enter the rows of
  their neighbours as the known value ``p_in``, folded into ``b``. The columns of ``A``
  belonging to masked cells are therefore empty too.

Face rule for a diffusivity field (``D`` given per cell, shape ``(nx, ny)``): the
flux between neighbouring cells ``c`` and ``n`` uses the harmonic mean

.. math::

    D_{cn} = \frac{2 D_c D_n}{D_c + D_n} \quad (D_{cn} = 0 \text{ if } D_c + D_n = 0),

which is the exact series conductance of two half cells and keeps the flux
continuous across a jump of D. On a Dirichlet face the cell's own ``D_c`` is used
over the half-cell distance ``Δx/2``, which is again the ghost rule above. A constant
field therefore gives exactly the operator of the scalar D. The resulting ``A`` is
symmetric (on the unknown cells) and negative semi-definite.

The D given to channel cells acts only on the faces to their neighbours: the
neighbour's own D places ``p_in`` at the channel cell centre (the paper's scheme with
uniform D); a very large D (the Carman–Kozeny value as φ → 1) doubles the coupling
and so places ``p_in`` on the shared face, like the x faces; zero cuts the channel
off from the medium.

Both :func:`laplacian_system` (sparse matrix) and :func:`apply_laplacian` (direct
stencil on a padded array) implement these rules independently, so either can check
the other.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .validation import check_bool_array, check_finite_nonnegative_array
from .geometry import HeleShawCell

__all__ = ["laplacian_system", "apply_laplacian", "face_diffusivities"]


def _check_cell(cell) -> HeleShawCell:
    if not isinstance(cell, HeleShawCell):
        raise TypeError(f"`cell` must be a HeleShawCell, got {type(cell).__name__}")
    return cell


def _check_value(name: str, value) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"`{name}` must be a real number [Pa], got {value!r}") from None
    if not np.isfinite(number):
        raise ValueError(f"`{name}` must be finite, got {number}")
    return number


def _diffusivity_field(diffusivity, shape: tuple[int, int]) -> np.ndarray | float:
    """Return a scalar D as float or a D field as a float array of the grid shape."""
    if np.ndim(diffusivity) == 0:
        return float(check_finite_nonnegative_array("diffusivity", diffusivity))
    arr = np.asarray(diffusivity)
    if arr.shape != tuple(shape):
        raise ValueError(
            f"`diffusivity` must be a scalar or an array of the grid shape {tuple(shape)} "
            f"([x, y] like py-pde data), got shape {arr.shape}"
        )
    return check_finite_nonnegative_array("diffusivity", arr, shape)


def _mask(channel_mask, shape: tuple[int, int]) -> np.ndarray:
    if channel_mask is None:
        return np.zeros(shape, dtype=bool)
    return check_bool_array("channel_mask", channel_mask, shape)


def _harmonic(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    total = a + b
    out = np.zeros(np.broadcast(a, b).shape)
    np.divide(2.0 * a * b, total, out=out, where=total > 0)
    return out


def face_diffusivities(cell: HeleShawCell, diffusivity=1.0):
    """Diffusivities on the cell faces [m²/s], by the harmonic-mean face rule.

    Parameters
    ----------
    cell : HeleShawCell
        Grid and geometry.
    diffusivity : float or array_like, shape (nx, ny)
        D [m²/s] per cell, or one value for all cells.

    Returns
    -------
    d_x : numpy.ndarray, shape (nx + 1, ny)
        D on the faces normal to x; ``d_x[i]`` is the face between cells ``i − 1``
        and ``i``; rows 0 and nx are the Dirichlet faces (the adjacent cell's D).
    d_y : numpy.ndarray, shape (nx, ny + 1)
        D on the faces normal to y; columns 0 and ny are the sealed walls (zero).
    """
    cell = _check_cell(cell)
    nx, ny = cell.shape
    d = _diffusivity_field(diffusivity, (nx, ny))
    d = np.broadcast_to(np.asarray(d, dtype=float), (nx, ny))
    d_x = np.empty((nx + 1, ny))
    d_x[0] = d[0]
    d_x[-1] = d[-1]
    d_x[1:-1] = _harmonic(d[:-1], d[1:])
    d_y = np.zeros((nx, ny + 1))
    d_y[:, 1:-1] = _harmonic(d[:, :-1], d[:, 1:])
    return d_x, d_y


def laplacian_system(
    cell: HeleShawCell,
    channel_mask=None,
    diffusivity=1.0,
    p_in: float = 1.0,
    p_out: float = 0.0,
) -> tuple[sp.csr_matrix, np.ndarray]:
    r"""Sparse finite-volume operator ``(A, b)`` with ``dP/dt = A P + b``.

    Discretises ``∇·(D ∇P)`` (paper eq:Diffusion; with ``D = 1`` the Laplacian of
    eq:LP) on the cell-centred grid of ``cell`` with the boundary and mask
    conventions of this module: ``p_in`` on the face ``x = 0`` and inside the
    channel, ``p_out`` on the face ``x = length``, zero flux across ``y = 0`` and
    ``y = width``. For a cell ``(i, j)`` with unknown neighbours::

        (A P)_ij = [D_{i+½,j}(P_{i+1,j} − P_ij) − D_{i−½,j}(P_ij − P_{i−1,j})] / Δx²
                 + [D_{i,j+½}(P_{i,j+1} − P_ij) − D_{i,j−½}(P_ij − P_{i,j−1})] / Δy²

    where a Dirichlet face contributes ``2 D_ij (p_face − P_ij) / Δx²`` and a masked
    neighbour contributes with ``P = p_in``; those known parts go to ``b``.

    Parameters
    ----------
    cell : HeleShawCell
        Grid (``nx × ny`` cells of ``Δx × Δy``; Δx ≠ Δy is supported).
    channel_mask : array_like of bool, shape (nx, ny), optional
        True inside the air channel, where ``P = p_in`` is imposed.
    diffusivity : float or array_like, shape (nx, ny)
        D [m²/s], scalar or per cell (harmonic mean on faces, see module docstring).
    p_in : float
        Inlet and channel pressure [Pa].
    p_out : float
        Outlet pressure [Pa].

    Returns
    -------
    A : scipy.sparse.csr_matrix, shape (N, N), N = nx·ny
        Coupling matrix [1/s]; rows and columns of masked cells are empty.
    b : numpy.ndarray, shape (N,)
        Known contributions [Pa/s]; zero on masked cells.

    Notes
    -----
    The construction is vectorised: each row has at most five entries in the fixed
    column order ``k − ny, k − 1, k, k + 1, k + ny``, so the CSR arrays are written
    directly, already sorted, without a COO conversion; the cost is a few array passes
    over the grid.
    """
    cell = _check_cell(cell)
    nx, ny = cell.shape
    n = nx * ny
    dx, dy = cell.spacings
    mask = _mask(channel_mask, (nx, ny))
    p_in = _check_value("p_in", p_in)
    p_out = _check_value("p_out", p_out)
    d_x, d_y = face_diffusivities(cell, diffusivity)

    free = ~mask
    # coupling coefficients through each face [1/s]; ``west[i, j]`` couples (i, j)
    # with (i − 1, j) etc. Boundary faces of the domain are handled separately.
    west = d_x[:-1] / dx**2
    east = d_x[1:] / dx**2
    south = d_y[:, :-1] / dy**2
    north = d_y[:, 1:] / dy**2

    # Dirichlet faces: half-cell distance doubles the coupling (ghost = 2v − P)
    diag = -(west + east + south + north)
    diag[0] -= west[0]
    diag[-1] -= east[-1]
    rhs = np.zeros((nx, ny))
    rhs[0] += 2.0 * west[0] * p_in
    rhs[-1] += 2.0 * east[-1] * p_out

    # neighbour couplings, zero across the domain boundary
    off_w = west.copy()
    off_w[0] = 0.0
    off_e = east.copy()
    off_e[-1] = 0.0
    off_s = south  # zero on j = 0 already (sealed wall has D = 0)
    off_n = north

    # masked neighbours are known values: their coupling moves into b
    if mask.any():
        nb_mask = np.zeros((4, nx, ny), dtype=bool)
        nb_mask[0, 1:] = mask[:-1]  # west neighbour masked
        nb_mask[1, :-1] = mask[1:]  # east
        nb_mask[2, :, 1:] = mask[:, :-1]  # south
        nb_mask[3, :, :-1] = mask[:, 1:]  # north
        for k, coeff in enumerate((off_w, off_e, off_s, off_n)):
            rhs += np.where(nb_mask[k], coeff, 0.0) * p_in
        off_w = np.where(nb_mask[0], 0.0, off_w)
        off_e = np.where(nb_mask[1], 0.0, off_e)
        off_s = np.where(nb_mask[2], 0.0, off_s)
        off_n = np.where(nb_mask[3], 0.0, off_n)
    rhs[mask] = 0.0

    idx = np.arange(n).reshape(nx, ny)
    # columns and values in sorted column order per row
    cols = np.stack([idx - ny, idx - 1, idx, idx + 1, idx + ny], axis=-1).reshape(n, 5)
    vals = np.stack([off_w, off_s, diag, off_n, off_e], axis=-1).reshape(n, 5)
    keep = np.zeros((nx, ny, 5), dtype=bool)
    keep[1:, :, 0] = True
    keep[:, 1:, 1] = True
    keep[:, :, 2] = True
    keep[:, :-1, 3] = True
    keep[:-1, :, 4] = True
    # structural zeros of couplings to masked cells are dropped; rows of masked cells
    # are empty
    keep[..., [0, 1, 3, 4]] &= np.stack([off_w, off_s, off_n, off_e], axis=-1) != 0
    keep &= free[..., None]
    keep = keep.reshape(n, 5)

    counts = keep.sum(axis=1)
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(counts, out=indptr[1:])
    indices = cols[keep].astype(np.int32 if n < 2**31 else np.int64)
    data = vals[keep]
    matrix = sp.csr_matrix((data, indices, indptr.astype(indices.dtype)), shape=(n, n))
    matrix.has_sorted_indices = True
    return matrix, rhs.ravel()


def apply_laplacian(
    pressure,
    cell: HeleShawCell,
    channel_mask=None,
    diffusivity=1.0,
    p_in: float = 1.0,
    p_out: float = 0.0,
) -> np.ndarray:
    """Evaluate ``∇·(D ∇P)`` with a direct stencil; equals ``A @ P + b``.

    Same discretisation and conventions as :func:`laplacian_system`, computed on a
    ghost-padded copy of the field: cells inside the mask are replaced by ``p_in``,
    ghost values are ``2 p_face − P`` on the x faces and ``P`` on the y walls.

    Parameters
    ----------
    pressure : array_like, shape (nx, ny)
        Pressure field [Pa] in py-pde's ``[x, y]`` layout.
    cell, channel_mask, diffusivity, p_in, p_out
        As for :func:`laplacian_system`.

    Returns
    -------
    numpy.ndarray, shape (nx, ny)
        Rate of change [Pa/s]; zero inside the mask.
    """
    cell = _check_cell(cell)
    nx, ny = cell.shape
    dx, dy = cell.spacings
    pressure = np.asarray(pressure, dtype=float)
    if pressure.shape != (nx, ny):
        raise ValueError(
            f"`pressure` must have the grid shape {(nx, ny)}, got {pressure.shape}"
        )
    mask = _mask(channel_mask, (nx, ny))
    p_in = _check_value("p_in", p_in)
    p_out = _check_value("p_out", p_out)
    d = np.broadcast_to(
        np.asarray(_diffusivity_field(diffusivity, (nx, ny)), dtype=float), (nx, ny)
    )

    field = np.where(mask, p_in, pressure)
    pad = np.empty((nx + 2, ny + 2))
    pad[1:-1, 1:-1] = field
    pad[0, 1:-1] = 2.0 * p_in - field[0]
    pad[-1, 1:-1] = 2.0 * p_out - field[-1]
    pad[:, 0] = pad[:, 1]
    pad[:, -1] = pad[:, -2]
    # diffusivity padded by reflection: a Dirichlet face then gets D_c (harmonic mean
    # of D_c with itself), a wall gets zero flux because the ghost equals the cell
    dpad = np.pad(d, 1, mode="edge")
    centre = pad[1:-1, 1:-1]
    dc = dpad[1:-1, 1:-1]
    rate = (
        _harmonic(dc, dpad[2:, 1:-1]) * (pad[2:, 1:-1] - centre)
        - _harmonic(dc, dpad[:-2, 1:-1]) * (centre - pad[:-2, 1:-1])
    ) / dx**2 + (
        _harmonic(dc, dpad[1:-1, 2:]) * (pad[1:-1, 2:] - centre)
        - _harmonic(dc, dpad[1:-1, :-2]) * (centre - pad[1:-1, :-2])
    ) / dy**2
    rate[mask] = 0.0
    return rate
