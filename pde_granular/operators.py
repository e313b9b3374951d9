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
  ``2 p_face − P`` (py-pde's ``{"value": v}``). Where the image shows channel
  between the face x = 0 and a column-0 centre (a channel lining the inlet, thinner
  than half a cell), ``p_in`` sits at the channel's edge instead, by the rule of
  eq:channeledge with θ from the x− entry of the edge fractions.
* ``y = 0`` and ``y = width``: zero flux (ghost value ``P``).
* Cells inside ``channel_mask`` are not unknowns: they are held at ``p_in``. Their rows
  of ``A`` and ``b`` are zero (so ``dP/dt = 0`` there) and the columns of ``A``
  belonging to them are empty too.
* The channel's edge carries ``p_in`` where the edge is, not at the channel cells'
  centres (see "Channel edge" below): by default on the face shared by a free cell
  and a channel cell, the rule of the x faces.

Face rule for a diffusivity field (``D`` given per cell, shape ``(nx, ny)``): the
flux between neighbouring cells ``c`` and ``n`` uses the harmonic mean

.. math::

    D_{cn} = \frac{2 D_c D_n}{D_c + D_n} \quad (D_{cn} = 0 \text{ if } D_c + D_n = 0),

which is the exact series conductance of two half cells and keeps the flux
continuous across a jump of D. On a Dirichlet face the cell's own ``D_c`` is used
over the half-cell distance ``Δx/2``, which is again the ghost rule above. A constant
field therefore gives exactly the operator of the scalar D. The resulting ``A`` is
symmetric (on the unknown cells) and negative semi-definite.

Channel edge (ghost-fluid rule, eq:channeledge). The channel edge crosses the segment
from the centre of a free cell ``c`` to the centre of a channel neighbour ``n`` at the
distance ``θ h`` from ``c`` (``h`` the spacing along the segment, ``0 < θ ≤ 1``).
The linear extrapolation through ``P_c`` and the edge value ``p_in`` gives the ghost
value at the centre of ``n``

.. math::

    P_g = P_c + (p_{in} − P_c)/θ, \qquad
    D_c \frac{P_g − P_c}{h^2} = \frac{D_c}{θ h^2}(p_{in} − P_c),
    \label{eq:channeledge}

i.e. the flux of the free cell's own conductance over the distance to the edge.
``θ = 1/2`` (the default: the edge on the shared face) is the ghost ``2 p_in − P_c``
of the x faces; ``θ = 1`` is the older rule that puts ``p_in`` at the channel cell's
centre, half a cell inside the channel, which is first order in ``h``. With the
edge's true position (:func:`channel_edge_fractions` measures it on the camera image)
the local truncation error is O(1) only in the cells touching the edge, and the
solution converges at second order (Gibou, Fedkiw, Cheng & Kang 2002, J. Comput.
Phys. 176, 205). Only the diagonal and ``b`` change, so ``A`` stays symmetric and an
M-matrix (the discrete maximum principle holds) for every θ. θ is kept at least
:data:`THETA_MIN`: a smaller distance would make the coupling, hence the stiffness of
the system, unbounded for an edge that passes through a cell centre.

Both :func:`laplacian_system` (sparse matrix) and :func:`apply_laplacian` (direct
stencil on a padded array) implement these rules independently, so either can check
the other.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .validation import check_bool_array, check_finite_nonnegative_array
from .geometry import HeleShawCell

__all__ = [
    "THETA_MIN",
    "apply_laplacian",
    "channel_edge_fractions",
    "check_edge_fractions",
    "edge_couplings",
    "face_diffusivities",
    "laplacian_system",
    "masked_neighbours",
]

#: Smallest distance from a free cell centre to the channel edge, in units of the
#: spacing (eq:channeledge). The coupling to the edge is ``1/θ``: at 0.05 the
#: Gershgorin bound of the operator grows by at most 3.25 times (the Chebyshev degree
#: by 1.8 times) and the edge is displaced by at most 5 % of a cell.
THETA_MIN = 0.05
#: The four neighbour directions of the edge-fraction arrays, in their order:
#: (di, dj) of the neighbour of cell (i, j).
DIRECTIONS = ((-1, 0), (1, 0), (0, -1), (0, 1))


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


def masked_neighbours(mask: np.ndarray) -> np.ndarray:
    """Which neighbour of each free cell lies in the channel.

    Parameters
    ----------
    mask : numpy.ndarray of bool, shape (nx, ny)
        Channel mask.

    Returns
    -------
    numpy.ndarray of bool, shape (4, nx, ny)
        ``out[k, i, j]``: cell (i, j) is free and its neighbour in direction
        :data:`DIRECTIONS` ``[k]`` (x−, x+, y−, y+) is a channel cell. Neighbours
        outside the grid never count.
    """
    mask = np.asarray(mask, dtype=bool)
    out = np.zeros((4,) + mask.shape, dtype=bool)
    out[0, 1:] = mask[:-1]
    out[1, :-1] = mask[1:]
    out[2, :, 1:] = mask[:, :-1]
    out[3, :, :-1] = mask[:, 1:]
    out &= ~mask
    return out


def check_edge_fractions(edge_fractions, shape) -> np.ndarray:
    """Validate θ of eq:channeledge and return it as a ``(4, nx, ny)`` float array.

    Parameters
    ----------
    edge_fractions : None, float or array_like, shape (4, nx, ny)
        Distance [spacings] from each cell centre to the channel edge towards its
        neighbour in direction x−, x+, y−, y+ (read only where that neighbour is a
        channel cell and the cell itself is free). None means 1/2: the edge on the
        shared face. Values must lie in (0, 1]; those below :data:`THETA_MIN` are
        raised to it. The x− entries of the free cells of column 0 are read too: the
        distance to the inlet's ``p_in`` (1/2: the face x = 0; larger values are
        lowered to 1/2).
    shape : tuple of int
        Grid shape ``(nx, ny)``.
    """
    shape = tuple(shape)
    if edge_fractions is None:
        return np.full((4,) + shape, 0.5)
    theta = np.asarray(edge_fractions, dtype=float)
    if theta.ndim != 0 and theta.shape != (4,) + shape:
        raise ValueError(
            f"`edge_fractions` must be a number or an array of shape {(4,) + shape} "
            f"(directions x-, x+, y-, y+ of each [x, y] cell), got shape {theta.shape}"
        )
    if not np.all(np.isfinite(theta)) or np.any(theta <= 0) or np.any(theta > 1):
        raise ValueError(
            "`edge_fractions` must lie in (0, 1]: the channel edge lies between a free "
            "cell centre and the centre of its channel neighbour (1/2: on their face)"
        )
    theta = np.array(np.broadcast_to(np.maximum(theta, THETA_MIN), (4,) + shape), dtype=float)
    # the inlet's p_in is on its face or inside the cell, never beyond the face: a
    # number such as 1 (p_in at the channel cells' centres) leaves the inlet alone
    np.minimum(theta[0, 0], 0.5, out=theta[0, 0])
    return theta


def edge_couplings(mask, edge_fractions, spacings) -> np.ndarray:
    """Coupling ``1/(θ h²)`` [1/m²] of each free cell to the channel edge (eq:channeledge).

    Returns
    -------
    numpy.ndarray, shape (4, nx, ny)
        Zero where the neighbour in that direction is not a channel cell (or the cell
        is itself in the channel).
    """
    dx, dy = spacings
    theta = check_edge_fractions(edge_fractions, np.shape(mask))
    h2 = np.array([dx**2, dx**2, dy**2, dy**2])[:, None, None]
    return np.where(masked_neighbours(mask), 1.0 / (theta * h2), 0.0)


def channel_edge_fractions(cell: HeleShawCell, mask, image_mask) -> np.ndarray:
    """Distance from free cell centres to the channel edge seen in an image [spacings].

    The camera resolves the channel several times finer than the grid. For every free
    cell with a channel neighbour, the pixels on the segment from the cell centre to
    the neighbour's centre are read along the pixel row (or column) through the
    centre; the edge is the near side of the first channel pixel, the position where
    the image's channel begins. That gives θ of eq:channeledge for the channel as the
    image draws it, pixel by pixel. Where the centre lies on the border between two
    pixel rows (columns), as it does in every other row when a cell holds an even
    number of pixels, the segment runs along that border and both rows touch it: the
    channel, a union of closed pixels, meets it at the nearer of their two edges.

    Parameters
    ----------
    cell : HeleShawCell
        Grid and geometry; the image spans the packing, its scale is taken from its
        shape (as in :meth:`HeleShawCell.mask_from_image`).
    mask : array_like of bool, shape (nx, ny)
        Grid channel mask, e.g. ``cell.mask_from_image(image_mask)``.
    image_mask : array_like of bool, shape (rows, cols)
        Channel in the image, ``[row, col] = [y, x]``.

    Returns
    -------
    numpy.ndarray, shape (4, nx, ny)
        θ in (0, 1] (at least :data:`THETA_MIN`); 1/2 where no channel neighbour.
        Where the segment shows no channel pixel at all (the cell became channel by
        its area, not along this line) θ = 1, the channel cell's centre. The x−
        entries of column 0 are the distance to the inlet's ``p_in`` instead (at most
        1/2, the face): a channel along the inlet thinner than half a cell moves it
        into the cell (see :func:`_inlet_fractions`).
    """
    mask = check_bool_array("mask", mask, cell.shape)
    img = np.asarray(image_mask)
    if img.ndim != 2 or img.dtype != np.bool_:
        raise ValueError("`image_mask` must be a 2-D boolean image [row, col]")
    nx, ny = cell.shape
    dx, dy = cell.spacings
    rows, cols = img.shape
    px, py = cell.length / cols, cell.width / rows
    theta = np.full((4, nx, ny), 0.5)
    touching = masked_neighbours(mask)
    for k, (di, dj) in enumerate(DIRECTIONS):
        ii, jj = np.nonzero(touching[k])
        if ii.size == 0:
            continue
        xc, yc = (ii + 0.5) * dx, (jj + 0.5) * dy
        if di:
            lines = img                                    # pixel rows, along x
            across, across_pitch = yc, py
            start, pitch, h, step = xc, px, dx, di
        else:
            lines = img.T                                  # pixel columns, along y
            across, across_pitch = xc, px
            start, pitch, h, step = yc, py, dy, dj
        line, other = _lines_through(across, across_pitch, len(lines))
        d_edge = _edge_distance(lines[line], start, pitch, h, step)
        # a centre on the border of two pixel lines (an even number of pixels per
        # cell): the segment runs along that border, and the channel's closed pixels
        # meet it at the nearer of the two lines' edges
        beside = other >= 0
        if beside.any():
            d_other = _edge_distance(lines[other[beside]], start[beside], pitch, h, step)
            d_edge[beside] = np.minimum(d_edge[beside], d_other)
        theta[k, ii, jj] = np.clip(d_edge / h, THETA_MIN, 1.0)
    theta[0, 0] = _inlet_fractions(cell, mask, img)
    return theta


def _lines_through(across: np.ndarray, pitch: float, n_lines: int):
    """Pixel lines holding points at ``across`` [m] (pixel ``pitch``, ``n_lines`` lines).

    Returns the line of each point and, where the point lies on the border of two
    lines (to 1e-6 of a pixel), the other one; −1 elsewhere.
    """
    u = across / pitch
    nearest = np.rint(u).astype(int)
    on_border = (np.abs(u - nearest) < 1e-6) & (nearest >= 1) & (nearest < n_lines)
    line = np.where(on_border, nearest, np.minimum(np.floor(u).astype(int), n_lines - 1))
    return line, np.where(on_border, nearest - 1, -1)


def _edge_distance(line: np.ndarray, start: np.ndarray, pitch: float, h: float,
                   step: int) -> np.ndarray:
    """Distance [m] from each ``start`` to the near side of the first channel pixel of
    its ``line`` (rows of a boolean array) in the direction ``step`` (±1), looked for
    over one spacing ``h``; ``h`` where there is none."""
    n, n_pix = line.shape
    first = np.floor(start / pitch).astype(int)
    n_steps = int(np.ceil(h / pitch)) + 1
    pix = first[:, None] + (np.arange(n_steps) * step)[None, :]
    inside = (pix >= 0) & (pix < n_pix)
    hit = np.zeros(pix.shape, dtype=bool)
    rows_idx = np.broadcast_to(np.arange(n)[:, None], pix.shape)
    hit[inside] = line[rows_idx[inside], pix[inside]]
    # the near side of a pixel seen from the centre, in the direction of travel
    near = (pix if step > 0 else pix + 1) * pitch
    distance = (near - start[:, None]) * step
    hit &= distance <= h * (1 + 1e-9)
    found = hit.any(axis=1)
    return np.where(found, distance[np.arange(n), hit.argmax(axis=1)], h)


def _inlet_fractions(cell: HeleShawCell, mask: np.ndarray, img: np.ndarray) -> np.ndarray:
    """θ towards the inlet face of the free cells of column 0 (eq:channeledge).

    A channel thinner than half a cell along the inlet is not a grid cell of the
    mask, yet it carries ``p_in`` closer to the cell centre than the face x = 0. Along
    the pixel row through the centre, the run of channel pixels that starts at the
    face ends at the edge: θ is the distance from the centre to the run's end (at
    least :data:`THETA_MIN`, where the run reaches the centre). 1/2, the face, where
    the row is not channel at x = 0 or where the cell is in the mask. A centre on the
    border of two rows takes the longer of their runs (the nearer edge).
    """
    rows, cols = img.shape
    dx, dy = cell.spacings
    px, py = cell.length / cols, cell.width / rows
    yc = (np.arange(cell.shape[1]) + 0.5) * dy
    line, other = _lines_through(yc, py, rows)
    n_pix = max(0, min(cols, int(np.ceil(0.5 * dx / px - 1e-9))))

    def run_from_face(rows_of_pixels):
        # channel pixels contiguous from the face, up to the cell centre
        if not n_pix:
            return np.zeros(len(rows_of_pixels), int)
        return np.cumprod(rows_of_pixels[:, :n_pix], axis=1).sum(axis=1)

    run = run_from_face(img[line])
    # a centre on the border of two rows: the nearer edge, the longer run
    beside = other >= 0
    run[beside] = np.maximum(run[beside], run_from_face(img[other[beside]]))
    theta = np.clip((0.5 * dx - run * px) / dx, THETA_MIN, 0.5)
    return np.where(mask[0], 0.5, theta)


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
    *,
    edge_fractions=None,
) -> tuple[sp.csr_matrix, np.ndarray]:
    r"""Sparse finite-volume operator ``(A, b)`` with ``dP/dt = A P + b``.

    Discretises ``∇·(D ∇P)`` (paper eq:Diffusion; with ``D = 1`` the Laplacian of
    eq:LP) on the cell-centred grid of ``cell`` with the boundary and mask
    conventions of this module: ``p_in`` on the face ``x = 0`` and inside the
    channel, ``p_out`` on the face ``x = length``, zero flux across ``y = 0`` and
    ``y = width``. For a cell ``(i, j)`` with unknown neighbours::

        (A P)_ij = [D_{i+½,j}(P_{i+1,j} − P_ij) − D_{i−½,j}(P_ij − P_{i−1,j})] / Δx²
                 + [D_{i,j+½}(P_{i,j+1} − P_ij) − D_{i,j−½}(P_ij − P_{i,j−1})] / Δy²

    where a Dirichlet face contributes ``2 D_ij (p_face − P_ij) / Δx²`` (the inlet
    ``D_ij (p_in − P_ij) / (θ Δx²)`` with the θ of its column-0 cell) and the face
    to a channel neighbour ``D_ij (p_in − P_ij) / (θ h²)`` (eq:channeledge, ``θ = 1/2``
    by default: again ``2 D_ij (p_in − P_ij)/h²``); those known parts go to ``b``.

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
    edge_fractions : float or array_like, shape (4, nx, ny), optional
        θ of eq:channeledge per cell and direction (x−, x+, y−, y+), see
        :func:`check_edge_fractions`; default 1/2 (the edge on the channel cells' faces).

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
    # the inlet's p_in at θ of the column-0 cells (1/2: the face; closer where a
    # channel thinner than half a cell lines the inlet, eq:channeledge)
    inlet = west[0] / check_edge_fractions(edge_fractions, (nx, ny))[0, 0]
    diag[0] += west[0] - inlet
    diag[-1] -= east[-1]
    rhs = np.zeros((nx, ny))
    rhs[0] += inlet * p_in
    rhs[-1] += 2.0 * east[-1] * p_out

    # neighbour couplings, zero across the domain boundary
    off_w = west.copy()
    off_w[0] = 0.0
    off_e = east.copy()
    off_e[-1] = 0.0
    off_s = south  # zero on j = 0 already (sealed wall has D = 0)
    off_n = north

    # channel neighbours are not unknowns: the face to each carries p_in at the
    # channel edge (eq:channeledge), with the free cell's own D over θ h; the
    # known part goes to b
    if mask.any():
        nb_mask = masked_neighbours(mask)
        edge = edge_couplings(mask, edge_fractions, (dx, dy))
        d_cell = np.broadcast_to(np.asarray(_diffusivity_field(diffusivity, (nx, ny)),
                                            dtype=float), (nx, ny))
        offs = [off_w, off_e, off_s, off_n]
        for k in range(4):
            coupling = d_cell * edge[k]
            diag = diag + np.where(nb_mask[k], offs[k] - coupling, 0.0)
            rhs += coupling * p_in
            offs[k] = np.where(nb_mask[k], 0.0, offs[k])
        off_w, off_e, off_s, off_n = offs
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
    *,
    edge_fractions=None,
) -> np.ndarray:
    """Evaluate ``∇·(D ∇P)`` with a direct stencil; equals ``A @ P + b``.

    Same discretisation and conventions as :func:`laplacian_system`, computed on a
    ghost-padded copy of the field: cells inside the mask are replaced by ``p_in``,
    ghost values are ``2 p_face − P`` on the x faces (``P + (p_in − P)/θ`` at the
    inlet) and ``P`` on the y walls; the
    face to a channel cell is then replaced by the flux to the channel edge,
    ``D_c (p_in − P_c)/(θ h²)`` (eq:channeledge).

    Parameters
    ----------
    pressure : array_like, shape (nx, ny)
        Pressure field [Pa] in py-pde's ``[x, y]`` layout.
    cell, channel_mask, diffusivity, p_in, p_out, edge_fractions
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
    theta = check_edge_fractions(edge_fractions, (nx, ny))
    pad = np.empty((nx + 2, ny + 2))
    pad[1:-1, 1:-1] = field
    # the inlet's p_in at θ from the column-0 centres (the face when θ = 1/2)
    pad[0, 1:-1] = field[0] + (p_in - field[0]) / theta[0, 0]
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
    if mask.any():
        # the harmonic faces to channel cells are replaced by the edge flux
        nb_mask = masked_neighbours(mask)
        edge = edge_couplings(mask, edge_fractions, (dx, dy))
        faces = (
            (_harmonic(dc, dpad[:-2, 1:-1]), pad[:-2, 1:-1], dx),
            (_harmonic(dc, dpad[2:, 1:-1]), pad[2:, 1:-1], dx),
            (_harmonic(dc, dpad[1:-1, :-2]), pad[1:-1, :-2], dy),
            (_harmonic(dc, dpad[1:-1, 2:]), pad[1:-1, 2:], dy),
        )
        for k, (d_face, value, h) in enumerate(faces):
            replaced = d * edge[k] * (p_in - centre) - d_face * (value - centre) / h**2
            rate = rate + np.where(nb_mask[k], replaced, 0.0)
    rate[mask] = 0.0
    return rate
