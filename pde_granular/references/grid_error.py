r"""An estimate of a run's pressure error that does not come from the run's own scheme.

A run's solver reports its time-integration error against its own spatial
discretisation; the spatial error of the grid is far larger and no part of that
report. :func:`grid_error_estimate` repeats the first frames of a run on a grid
``factor`` times as fine, with the run's masks (or, better, with the channel of the
camera images) and diffusivities, integrated by the paper's Crank–Nicolson scheme
(:func:`~pde_granular.references.crank_nicolson.crank_nicolson_reference`: the sparse
operator of :func:`~pde_granular.operators.laplacian_system`, α = 1/2, one
backward-Euler start after each mask change; its time error is of order 1e-6 p_in,
not the run's solver), and compares:

.. math::

    e_h \approx \frac{r^p}{r^p - 1}\,\bigl(P_h - I P_{h/r}\bigr)
    \label{eq:richardson}

with ``r`` the refinement factor (2), ``P_h`` the run's stored pressure, ``I P_{h/r}``
the fine field interpolated to
the coarse cell centres (the mean of the four fine cells around a centre, i.e. the
bilinear value there) and ``p`` the order of the scheme (2 for the channel edge at
its place, eq:channeledge). The estimate contains the run's time error too, since
``P_h`` is what the run stored. Where the error converges more slowly (the
re-entrant corners of the channel) the factor ``4/3`` underestimates it; the raw
difference is reported as well.

Both fields are compared at ``t_k`` before frame k's mask acts: the run's free cells
have not felt the channel cells added at ``t_k`` yet, so the fine field is read as it
ran over the frame before, not with p_in imposed in its own new cells. The error is
reported by region (:func:`error_regions`): the RMS over the packing, the maximum
beyond one cell from the re-entrant corners of the packing, where any scheme
converges slowly (:func:`corner_cells`), the maximum at them, and the maximum next to
the cells the channel reached one frame before.

While the channel has not yet formed (empty masks) the exact solution is the 1-D
series :func:`~pde_granular.references.analytic.analytic_pressure_1d`, and the run's
error against it is reported directly.
"""

from __future__ import annotations

import numpy as np

from ..geometry import HeleShawCell
from ..operators import channel_edge_fractions, masked_neighbours
from ..validation import check_positive
from .analytic import analytic_pressure_1d
from .crank_nicolson import crank_nicolson_reference

__all__ = ["corner_cells", "error_regions", "grid_error_estimate", "refined_cell",
           "refined_masks"]


def refined_cell(cell: HeleShawCell, factor: int = 2) -> HeleShawCell:
    """The same cell on a grid ``factor`` times as fine in x and y."""
    dx, dy = cell.spacings
    return HeleShawCell(length=cell.length, width=cell.width,
                        spacing=(dx / factor, dy / factor), gap=cell.gap,
                        pixel_size=cell.pixel_size)


def refined_masks(cell: HeleShawCell, masks, image_masks=None, factor: int = 2):
    """Channel masks and edge fractions of a run on the grid ``factor`` times as fine.

    Parameters
    ----------
    cell : HeleShawCell
        The run's cell.
    masks : array_like of bool, shape (n, nx, ny)
        The run's grid masks.
    image_masks : array_like of bool, shape (n, rows, cols), optional
        The camera's channel; when given the fine masks and edges come from it,
        otherwise each coarse cell becomes ``factor × factor`` fine cells and the
        edge lies on their faces (the run's own staircase, exactly).

    Returns
    -------
    fine : HeleShawCell
    fine_masks : numpy.ndarray of bool, shape (n, factor·nx, factor·ny)
    edges : numpy.ndarray, shape (n, 4, factor·nx, factor·ny), or None
    """
    fine = refined_cell(cell, factor)
    masks = np.asarray(masks, dtype=bool)
    if image_masks is None:
        return fine, masks.repeat(factor, axis=1).repeat(factor, axis=2), None
    fine_masks = np.stack([fine.mask_from_image(np.asarray(m, bool)) for m in image_masks])
    edges = np.stack([channel_edge_fractions(fine, g, m)
                      for g, m in zip(fine_masks, image_masks)])
    return fine, fine_masks, edges


def _reentrant_vertices(mask: np.ndarray) -> np.ndarray:
    """Vertices ``(nx + 1, ny + 1)`` of a grid that are re-entrant corners of the packing.

    A vertex with exactly one channel cell among its four, or two on a diagonal. The
    inlet face counts as channel (it carries ``p_in`` too: a channel reaching the inlet
    has no corner there), the sealed walls as mirrors and the outlet as packing.
    """
    pad = np.pad(mask, ((1, 0), (0, 0)), constant_values=True)        # inlet
    pad = np.pad(pad, ((0, 1), (0, 0)), constant_values=False)        # outlet
    pad = np.pad(pad, ((0, 0), (1, 1)), mode="edge")                  # sealed walls
    # the four cells around each vertex (vertex (a, b) between pad cells a, a+1, b, b+1)
    q00, q10 = pad[:-1, :-1], pad[1:, :-1]
    q01, q11 = pad[:-1, 1:], pad[1:, 1:]
    count = q00.astype(int) + q10 + q01 + q11
    return (count == 1) | ((count == 2) & (q00 == q11))


def corner_cells(mask, image_mask=None) -> np.ndarray:
    """Free cells within one cell of a re-entrant corner of the packing.

    A re-entrant corner of the packing (a convex corner of the channel, where the
    pressure is singular for any scheme and converges slowly) is a grid vertex with
    exactly one channel cell among its four, or two on a diagonal. The inlet face
    counts as channel (it carries ``p_in`` too: a channel reaching the inlet has no
    corner there), the sealed walls as mirrors and the outlet as packing. The cells
    returned are the free cells sharing such a vertex: their centres are 0.71 cells
    from it, the next ones at least 1.58.

    With ``image_mask`` the corners of the channel the image draws count as well: a
    channel one pixel wider than the grid sees, or a pixel standing out of its edge,
    has corners between the grid's vertices. The free cells whose closed area holds
    such a corner are returned too (their centres are at most 0.71 cells from it, as
    above). Where the grid holds an even number of pixels per cell a pixel corner can
    be a cell centre: the exact pressure there is ``p_in`` with an unbounded gradient
    beside it.

    Parameters
    ----------
    mask : array_like of bool, shape (nx, ny)
        Channel mask.
    image_mask : array_like of bool, shape (rows, cols), optional
        The channel in the image (``[row, col] = [y, x]``, spanning the packing).

    Returns
    -------
    numpy.ndarray of bool, shape (nx, ny)
    """
    mask = np.asarray(mask, dtype=bool)
    corner = _reentrant_vertices(mask)
    # a cell (i, j) has the vertices (i..i+1, j..j+1) of that array
    near = corner[:-1, :-1] | corner[1:, :-1] | corner[:-1, 1:] | corner[1:, 1:]
    if image_mask is not None:
        image = np.asarray(image_mask, dtype=bool).T
        nx, ny = mask.shape
        cols, rows = image.shape
        a, b = np.nonzero(_reentrant_vertices(image))
        # pixel vertex a is at grid coordinate X = a nx / cols: in cell floor(X), and
        # also in X - 1 when it lies on a face; integer arithmetic keeps that exact
        ia_lo = np.clip((a * nx - 1) // cols, 0, nx - 1)
        ia_hi = np.clip((a * nx) // cols, 0, nx - 1)
        jb_lo = np.clip((b * ny - 1) // rows, 0, ny - 1)
        jb_hi = np.clip((b * ny) // rows, 0, ny - 1)
        for ii in (ia_lo, ia_hi):
            for jj in (jb_lo, jb_hi):
                near[ii, jj] = True
    return near & ~mask


def error_regions(diff: list[np.ndarray], masks, *, invaded: list[np.ndarray] | None = None,
                  image_masks=None) -> dict:
    """Max and RMS of a pressure error over the regions the channel defines.

    Parameters
    ----------
    diff : list of numpy.ndarray, shape (nx, ny)
        Error per frame [any unit], read on the free cells of that frame's mask.
    masks : sequence of numpy.ndarray of bool, shape (nx, ny)
        The mask each error is measured outside of.
    invaded : list of numpy.ndarray of bool, optional
        Per frame, the free cells next to a channel cell added at the frame's start:
        their field has evolved for one frame only since ``p_in`` reached them.
    image_masks : sequence of numpy.ndarray of bool, shape (rows, cols), optional
        Per frame, the channel in the image that the reference solved: its corners
        count as corners too (``image_mask`` of :func:`corner_cells`).

    Returns
    -------
    dict
        ``rms`` over the packing; ``max``; ``max_beyond_corners`` (cells farther than
        one cell from a re-entrant corner, :func:`corner_cells`); ``max_corners``;
        ``corner_cells`` (count); with ``invaded``: ``max_invaded`` over those cells
        and ``max_beyond_corners_settled`` (beyond the corners and not next to the
        last frame's new channel cells).
    """
    free_vals, far_vals, corner_vals, settled_vals, invaded_vals = [], [], [], [], []
    n_corner = 0
    for k, (e, m) in enumerate(zip(diff, masks)):
        m = np.asarray(m, bool)
        near = corner_cells(m, None if image_masks is None else image_masks[k])
        n_corner += int(near.sum())
        free_vals.append(e[~m])
        far_vals.append(e[~m & ~near])
        corner_vals.append(e[near])
        if invaded is not None:
            settled_vals.append(e[~m & ~near & ~invaded[k]])
            invaded_vals.append(e[invaded[k] & ~m])

    def peak(values):
        flat = np.abs(np.concatenate(values)) if values else np.zeros(0)
        return float(flat.max()) if flat.size else 0.0

    everything = np.concatenate(free_vals)
    out = {"max": peak(free_vals), "rms": float(np.sqrt(np.mean(everything**2))),
           "max_beyond_corners": peak(far_vals), "max_corners": peak(corner_vals),
           "corner_cells": n_corner}
    if invaded is not None:
        out["max_beyond_corners_settled"] = peak(settled_vals)
        out["max_invaded"] = peak(invaded_vals)
    return out


def grid_error_estimate(cell: HeleShawCell, p_in: float, pressure, masks, diffusivity,
                        frame_interval: float, *, image_masks=None, factor: int = 2,
                        order: float = 2.0) -> dict:
    """Max and RMS pressure error of a run's first frames (eq:richardson).

    Parameters
    ----------
    cell : HeleShawCell
        The run's cell.
    p_in : float
        Injection overpressure [Pa].
    pressure : array_like, shape (n, nx, ny)
        The run's stored pressure [Pa] at ``t_k = k · frame_interval``, k = 0 … n−1,
        frame k's mask held at p_in.
    masks : array_like of bool, shape (n, nx, ny)
        The grid mask in force from ``t_k``.
    diffusivity : array_like, shape (n,)
        The uniform D [m²/s] in force from ``t_k``.
    frame_interval : float
        Δt between stored frames [s].
    image_masks : array_like of bool, shape (n, rows, cols), optional
        The camera's channel of each frame (the fine grid then sees the channel the
        image shows, not the run's staircase of it).
    factor : int
        Refinement of the comparison grid.
    order : float
        Convergence order p of eq:richardson.

    Returns
    -------
    dict
        ``max``, ``rms``: the estimate of eq:richardson relative to ``p_in``, over
        the packing (cells outside the run's channel) of frames 1 … n−1, each at
        ``t_k`` before frame k's mask acts; ``max_beyond_corners``, ``max_corners``,
        ``max_invaded`` and ``max_beyond_corners_settled`` the same over the regions
        of :func:`error_regions` (``corner_cells`` counts the corner cells over the
        frames); ``max_difference``: the plain ``max |P_h − I P_{h/2}|/p_in``; ``frames``,
        ``fine_spacing`` [m], ``factor``, ``order``, ``source`` (``"image"`` or
        ``"grid masks"``); ``analytic_max`` and ``analytic_frames`` when some frames
        have no channel yet, on the grid nor on the image (the error against
        eq:analytic over them, else absent).
    """
    p_in = check_positive("p_in", p_in)
    frame_interval = check_positive("frame_interval", frame_interval)
    pressure = np.asarray(pressure, dtype=float)
    masks = np.asarray(masks, dtype=bool)
    d = np.broadcast_to(np.asarray(diffusivity, dtype=float), (len(masks),))
    n = len(masks)
    if pressure.shape != masks.shape or pressure.shape[1:] != tuple(cell.shape) or n < 2:
        raise ValueError(
            f"`pressure` and `masks` must both have shape (n >= 2, {cell.shape[0]}, "
            f"{cell.shape[1]}); got {pressure.shape} and {masks.shape}")
    fine, fine_masks, edges = refined_masks(cell, masks, image_masks, factor)
    nx, ny = cell.shape
    # frame k − 1 runs with its mask, edges and D from t_{k−1} to t_k
    frames = crank_nicolson_reference(fine, p_in, d[: n - 1], fine_masks[: n - 1],
                                      frame_interval, 0.5, rannacher_steps=1,
                                      edge_fractions=None if edges is None else edges[: n - 1])
    diff, invaded = [], []
    h = factor // 2
    for k in range(1, n):
        # both fields at t_k before frame k's mask acts: the run's free cells have not
        # felt it yet, so neither may the fine field (frames[k − 1] holds p_in in the
        # fine mask of frame k − 1, the one it ran with)
        blocks = frames[k - 1].reshape(nx, factor, ny, factor)
        # the coarse centre lies on a fine vertex for an even factor: bilinear value
        centre = (blocks[:, h - 1:h + 1, :, h - 1:h + 1].mean(axis=(1, 3)) if factor % 2 == 0
                  else blocks[:, h, :, h])
        diff.append((pressure[k] - centre) / p_in)
        new = masks[k - 1] & ~(masks[k - 2] if k >= 2 else np.zeros_like(masks[0]))
        invaded.append(masked_neighbours(new).any(axis=0))
    scale = float(factor) ** order / (float(factor) ** order - 1.0)
    # the fine field at t_k ran with frame k − 1's image: its corners count as well
    regions = error_regions(diff, masks[1:], invaded=invaded,
                            image_masks=None if image_masks is None else image_masks[: n - 1])
    out = {
        **{key: (scale * v if key.startswith(("max", "rms")) else v)
           for key, v in regions.items()},
        "max_difference": regions["max"],
        "frames": n,
        "fine_spacing": float(min(fine.spacings)),
        "factor": int(factor),
        "order": float(order),
        "source": "grid masks" if image_masks is None else "image",
    }
    # a channel thinner than half a cell (the inlet's lining) leaves the grid mask empty
    # but reaches the stencil through its edge distances: the frames of eq:analytic are
    # those without a channel on the image as well
    shown = masks.reshape(n, -1).any(axis=1)
    if image_masks is not None:
        shown |= np.asarray(image_masks, dtype=bool).reshape(n, -1).any(axis=1)
    empty = [k for k in range(1, n) if not shown[:k + 1].any()]
    if empty:
        x = cell.x[:, None]
        errs = [np.abs(pressure[k] - analytic_pressure_1d(x, k * frame_interval, cell.length,
                                                          float(d[0]), p_in)).max() / p_in
                for k in empty if np.all(d[:k + 1] == d[0])]
        if errs:
            out["analytic_max"] = float(max(errs))
            out["analytic_frames"] = len(errs)
    return out
