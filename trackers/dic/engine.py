"""Subset-based local digital image correlation: :func:`correlate`.

Pipeline for one image pair (reference → deformed):

1. B-spline coefficients of the deformed image and the spline gradient of the
   reference, once per image (:mod:`.bspline`).
2. Subset centres on a regular grid of spacing ``step`` px whose full subsets lie in
   the image; a centre outside the region of interest is not correlated, and ROI
   pixels outside the mask are left out of the subsets that touch the boundary.
3. Starting guesses: either a previous result (warm start, all points solved in
   parallel) or integer FFT displacements at a few seed points.
4. IC-GN on every subset (:mod:`.icgn`), grown from the solved points by
   reliability-guided propagation (:mod:`.propagation`); disconnected regions get
   new seeds.

Points that could not be correlated carry NaN and a ``flag`` saying why.
"""

from __future__ import annotations

import warnings
from typing import Any, Sequence

import numpy as np
import xarray as xr

from pde_granular.solvers.threads import choose_threads

from .bspline import DEFAULT_INTERPOLATION, SplineImage, choose_interpolation, interpolation_order
from .icgn import (
    FLAG_MEANINGS,
    N_PARAMS,
    LOW_TEXTURE,
    NOT_REACHED,
    OK,
    OUTSIDE_ROI,
    solve_points,
)
from .propagation import INVALID, PENDING, SOLVED, propagate
from .seeds import choose_seed_points, integer_displacement

__all__ = ["correlate", "subset_template", "subset_grid", "prepare_image"]


# fewer subsets than this are solved on one thread: a parallel batch would hold a
# handful of subsets per thread and wait at its barrier for the slowest
_PARALLEL_MIN_SUBSETS = 256

#: dataset names of the warp parameters, in the layout of ``N_PARAMS``
_PARAM_NAMES = (
    "u", "du_dx", "du_dy", "v", "dv_dx", "dv_dy",
    "d2u_dx2", "d2u_dxdy", "d2u_dy2", "d2v_dx2", "d2v_dxdy", "d2v_dy2",
)


def subset_template(radius: int, shape: str = "circle") -> tuple[np.ndarray, np.ndarray]:
    """Pixel offsets ``(dx, dy)`` of a subset of the given radius [px].

    ``"circle"`` keeps the offsets with ``dx² + dy² ≤ radius²`` (Ncorr's subsets),
    ``"square"`` the full ``(2 radius + 1)²`` block.
    """
    r = int(radius)
    dy, dx = np.mgrid[-r : r + 1, -r : r + 1]
    if shape == "circle":
        keep = dx**2 + dy**2 <= r * r
    elif shape == "square":
        keep = np.ones_like(dx, dtype=bool)
    else:
        raise ValueError(f"`shape` must be 'circle' or 'square', got {shape!r}")
    return (
        np.ascontiguousarray(dx[keep], dtype=np.int64),
        np.ascontiguousarray(dy[keep], dtype=np.int64),
    )


def subset_grid(shape: tuple[int, int], radius: int, step: int) -> tuple[np.ndarray, np.ndarray]:
    """Subset centres ``(xs, ys)`` [px] used by :func:`correlate` for an image ``shape``.

    Centres sit every ``step`` px from ``radius`` on, so that whole subsets fit.
    """
    rows, cols = shape
    xs = np.arange(radius, cols - radius, step, dtype=np.int64)
    ys = np.arange(radius, rows - radius, step, dtype=np.int64)
    return xs, ys


def _auto_interpolation(reference: Any) -> str:
    """The order "auto" gives both images of a pair, from the reference.

    A :class:`SplineImage` keeps its order; an image that :func:`prepare_image` will
    refuse gets "bicubic", so that the error message is about the image.
    """
    if isinstance(reference, SplineImage):
        return "quintic" if reference.order == 5 else "bicubic"
    arr = np.asarray(reference)
    if arr.ndim != 2 or min(arr.shape) < 2 or not np.issubdtype(arr.dtype, np.number) \
            or np.iscomplexobj(arr) or not np.all(np.isfinite(arr)):
        return "bicubic"
    return choose_interpolation(arr.astype(np.float64))


def prepare_image(image: Any, name: str,
                  interpolation: str | int = DEFAULT_INTERPOLATION) -> SplineImage:
    """Validate an image and wrap it as a :class:`SplineImage` (kept if already one)."""
    if isinstance(image, SplineImage):
        if image.order != interpolation_order(interpolation, image.image):
            return SplineImage(image.image, interpolation)
        return image
    arr = np.asarray(image)
    if arr.ndim != 2:
        raise ValueError(f"`{name}` must be a 2-D image [row, col], got shape {arr.shape}")
    if not (np.issubdtype(arr.dtype, np.number) or arr.dtype == np.bool_):
        raise TypeError(f"`{name}` must be a numeric image, got dtype {arr.dtype}")
    if np.iscomplexobj(arr):
        raise TypeError(f"`{name}` must be real-valued, got dtype {arr.dtype}")
    arr = arr.astype(np.float64)
    if not np.all(np.isfinite(arr)):
        bad = int(np.count_nonzero(~np.isfinite(arr)))
        raise ValueError(
            f"`{name}` contains {bad} NaN or infinite pixels; replace them by finite "
            "values and exclude them with the `roi` mask"
        )
    return SplineImage(arr, interpolation)


def _check_pair(reference: Any, deformed: Any) -> None:
    """Frames of one sequence must agree in shape and (for raw arrays) dtype."""
    ra = reference.image if isinstance(reference, SplineImage) else np.asarray(reference)
    da = deformed.image if isinstance(deformed, SplineImage) else np.asarray(deformed)
    if ra.shape != da.shape:
        raise ValueError(
            f"`reference` and `deformed` must have the same shape, got {ra.shape} "
            f"and {da.shape}"
        )
    if not isinstance(reference, SplineImage) and not isinstance(deformed, SplineImage):
        if ra.dtype != da.dtype:
            raise TypeError(
                f"`reference` and `deformed` must have the same dtype (frames of one "
                f"camera), got {ra.dtype} and {da.dtype}; convert both explicitly"
            )


def _guess_from_dataset(
    guess: Any, xs: np.ndarray, ys: np.ndarray
) -> np.ndarray:
    """Initial warp parameters (ny, nx, N_PARAMS) from a previous result on the same grid."""
    if isinstance(guess, xr.Dataset):
        gx = np.asarray(guess["x"].values)
        gy = np.asarray(guess["y"].values)
        if gx.shape != xs.shape or gy.shape != ys.shape or not (
            np.allclose(gx, xs) and np.allclose(gy, ys)
        ):
            raise ValueError(
                "`initial_guess` must be a result on the same subset grid (same `x`, `y` "
                f"coordinates in px); got x of size {gx.size}, y of size {gy.size}, "
                f"expected {xs.size} and {ys.size}"
            )
        out = np.zeros((ys.size, xs.size, N_PARAMS))
        out[..., 0] = guess["u"].values
        out[..., 3] = guess["v"].values
        for j, name in enumerate(_PARAM_NAMES):
            if name is not None and name in guess:
                out[..., j] = guess[name].values
        return out
    u, v = guess
    out = np.zeros((ys.size, xs.size, N_PARAMS))
    out[..., 0] = np.broadcast_to(np.asarray(u, dtype=float), (ys.size, xs.size))
    out[..., 3] = np.broadcast_to(np.asarray(v, dtype=float), (ys.size, xs.size))
    return out


def correlate(
    reference: Any,
    deformed: Any,
    subset_radius: int = 20,
    step: int = 3,
    *,
    roi: np.ndarray | None = None,
    shape: str = "circle",
    shape_order: int = 1,
    interpolation: str = DEFAULT_INTERPOLATION,
    seeds: Sequence[tuple[float, float]] | None = None,
    initial_guess: Any = None,
    search_radius: int = 40,
    n_seeds: int = 4,
    max_seeds: int = 32,
    max_failed_seeds: int = 2,
    max_iterations: int = 30,
    tolerance: float = 1e-3,
    min_correlation: float = 0.8,
    min_subset_fraction: float = 0.5,
    min_texture: float = 0.02,
    batch_size: int = 128,
    coarse_factor: int = 4,
    parallel: bool | None = None,
) -> xr.Dataset:
    """Local subset DIC between two images, returning displacements on a grid.

    Parameters
    ----------
    reference, deformed : ndarray (rows, cols) or SplineImage
        Grey-value images ``[row, col] = [y, x]``, same shape and dtype, finite.
    subset_radius : int
        Subset radius [px] (paper: 20).
    step : int
        Spacing of the subset centres [px] (paper: 3).
    roi : ndarray of bool (rows, cols), optional
        True where the image shows material; centres outside are NaN
        (``flag = outside_roi``) and outside pixels are dropped from the subsets.
    shape : {"circle", "square"}
        Subset shape.
    shape_order : {0, 1, 2}
        Shape function: 0 rigid translation, 1 affine (first order), 2 quadratic
        (second order; adds ``d2u_dx2 … d2v_dy2`` [1/px], resolves shorter
        wavelengths at about 2.5 times the cost).
    interpolation : {"bicubic", "auto", "quintic"}
        B-spline order for the deformed image. "bicubic" (default); "auto" measures
        the speckle radius of the reference (:func:`~trackers.dic.bspline.speckle_radius`;
        a :class:`SplineImage` reference keeps its order) and takes quintic splines
        below 1.5 px, where bicubic ones leave a bias of up to 4e-3 px on Gaussian
        speckle. Bicubic stays the default because on the virtual experiment's
        ideal-camera film quintic splines doubled the error at rest (table in the
        README, *Image correlation*) at two to four times the cost.
    seeds : sequence of (x, y) [px], optional
        Seed positions (snapped to the nearest grid point); default: ``n_seeds``
        points spread over the ROI.
    initial_guess : xarray.Dataset or (u, v), optional
        Warm start: a previous :func:`correlate` result on the same grid (its ``u, v``
        and gradients), or a uniform displacement ``(u, v)`` [px]. Points whose warm
        start fails are re-solved by propagation from their neighbours.
    search_radius : int
        Largest displacement searched by the FFT at seed points [px].
    n_seeds, max_seeds : int
        Seeds placed at the start, and the most seeds placed in total (new seeds go
        into regions the propagation could not reach).
    max_failed_seeds : int
        Stop seeding after this many seeds in a row failed; the points left are
        flagged ``not_reached``. In a warm-started film the unreached points are
        those that failed in the previous pair (mostly subsets cut by the opening
        channel). On the default scene's 119 pairs, seeding them up to 32 times per
        pair took 30 % of the correlation time (40 s against 27 s) and recovered
        12 of 1.41 million points.
    max_iterations : int
        Gauss–Newton iterations per subset.
    tolerance : float
        Convergence when ``|Δu|² + |Δv|² + R² Σ|Δ∇u|²`` < tolerance² [px]. The
        returned warp includes that last update, so its remaining error is of second
        order: 1e-3 px gives the same displacements as 1e-4 px to about 1e-6 px
        (measured on rendered speckles) with fewer iterations.
    min_correlation : float
        Smallest accepted ZNCC; worse points are NaN (``flag = low_correlation``).
    min_subset_fraction : float
        Smallest fraction of the subset template that must lie inside the ROI.
    min_texture : float
        Smallest admissible standard deviation of a subset's grey values, relative to
        that of the whole reference image (textureless subsets are NaN).
    batch_size : int
        Subsets solved in parallel per propagation step.
    coarse_factor : int
        Cold start without explicit seeds: propagate first over every
        ``coarse_factor``-th grid point, then start all points from the nearest coarse
        solution (1 propagates over the full grid directly).
    parallel : bool or None
        ``None`` (default): as many numba threads as there are free cores
        (:func:`pde_granular.solvers.threads.choose_threads`; one on a loaded
        machine, where two threads were measured from 0.8 to 1.4 times the serial
        time, ``benchmarks/threads_under_load.py``). True:
        numba's current thread count (``numba.set_num_threads``); False: one thread.

    Returns
    -------
    xarray.Dataset
        On coordinates ``y``, ``x`` (subset centres, px): ``u``, ``v`` [px],
        ``du_dx, du_dy, dv_dx, dv_dy`` [1] (shape-function gradients),
        ``correlation`` (ZNCC = 1 − ZNSSD/2), ``converged`` (int8), ``iterations``,
        ``flag`` (int8, see its ``flag_meanings``). Non-correlated points are NaN.

    Examples
    --------
    >>> from pde_granular.virtual import speckle_pattern, render_speckles
    >>> pattern = speckle_pattern((80, 80), seed=1)
    >>> ref = render_speckles(pattern, (80, 80))
    >>> moved = render_speckles(pattern, (80, 80), displacement=(0.4, -0.2))
    >>> res = correlate(ref, moved, subset_radius=15, step=10)
    >>> round(float(res.u.mean()), 2), round(float(res.v.mean()), 2)
    (0.4, -0.2)
    """
    import numba as nb

    _check_pair(reference, deformed)
    if str(interpolation).lower() == "auto":
        interpolation = _auto_interpolation(reference)
    ref = prepare_image(reference, "reference", interpolation)
    cur = prepare_image(deformed, "deformed", interpolation)
    rows, cols = ref.shape
    radius = int(subset_radius)
    if radius != subset_radius or radius < 1:
        raise ValueError(f"`subset_radius` must be a positive integer [px], got {subset_radius!r}")
    if int(step) != step or step < 1:
        raise ValueError(f"`step` must be a positive integer [px], got {step!r}")
    step = int(step)
    if 2 * radius + 1 > min(rows, cols):
        raise ValueError(
            f"`subset_radius` = {radius} px needs images of at least {2 * radius + 1} px "
            f"on each side, got {rows} × {cols}"
        )
    if shape_order not in (0, 1, 2):
        raise ValueError(
            f"`shape_order` must be 0 (translation), 1 (affine) or 2 (quadratic), got "
            f"{shape_order!r}"
        )
    if not 0 <= min_subset_fraction <= 1:
        raise ValueError(f"`min_subset_fraction` must lie in [0, 1], got {min_subset_fraction}")
    if roi is None:
        roi_arr = np.ones((rows, cols), dtype=bool)
    else:
        roi_arr = np.asarray(roi)
        if roi_arr.dtype != np.bool_:
            raise TypeError(f"`roi` must be a boolean image (True = material), got dtype {roi_arr.dtype}")
        if roi_arr.shape != (rows, cols):
            raise ValueError(f"`roi` must have the image shape {(rows, cols)}, got {roi_arr.shape}")
        roi_arr = np.ascontiguousarray(roi_arr)

    off_x, off_y = subset_template(radius, shape)
    min_points = max(int(np.ceil(min_subset_fraction * off_x.size)), 7)
    xs, ys = subset_grid((rows, cols), radius, step)
    nxg, nyg = xs.size, ys.size
    valid = roi_arr[np.ix_(ys, xs)]

    global_std = float(np.std(ref.image[roi_arr])) if roi_arr.any() else 0.0
    min_variance = max((min_texture * global_std) ** 2, 1e-300)
    if not roi_arr.any():
        warnings.warn(
            "the ROI is empty (no pixel is True): every subset is flagged `outside_roi`",
            RuntimeWarning,
            stacklevel=2,
        )
    elif global_std == 0.0:
        warnings.warn(
            "the reference image has no texture (constant grey value) inside the ROI; "
            "every subset is flagged `low_texture`",
            RuntimeWarning,
            stacklevel=2,
        )

    grad_x, grad_y = ref.gradient
    order = cur.order
    kernel_args = (
        ref.image, grad_x, grad_y, roi_arr, cur.coef, order, xs, ys, off_x, off_y,
        min_points, min_variance, int(shape_order), int(max_iterations), float(tolerance),
        float(min_correlation),
    )
    threads_before = nb.get_num_threads()
    if parallel is None:
        nb.set_num_threads(choose_threads(int(valid.sum()), min_work=_PARALLEL_MIN_SUBSETS))
    elif not parallel:
        nb.set_num_threads(1)
    n_threads = nb.get_num_threads()
    solve = dict(
        kernel_args=kernel_args, ref=ref, cur=cur, radius=radius,
        search_radius=int(search_radius), n_seeds=int(n_seeds), max_seeds=int(max_seeds),
        max_failed_seeds=int(max_failed_seeds),
        batch_size=int(batch_size), n_threads=n_threads, textured=global_std > 0.0,
    )
    try:
        guess = None
        if initial_guess is not None:
            guess = _guess_from_dataset(initial_guess, xs, ys)
        elif seeds is None and coarse_factor > 1 and min(nxg, nyg) >= 4 * coarse_factor:
            # coarse-to-fine cold start: reliability-guided growth over every
            # `coarse_factor`-th point only, then all points at once from the nearest
            # coarse solution (parallel and cache-friendly, unlike a long serial front)
            c = int(coarse_factor)
            xs_c, ys_c = xs[::c], ys[::c]
            p_c, _, st_c, _ = _solve_grid(xs_c, ys_c, valid[::c, ::c], None, None, **solve)
            p_c[st_c != OK] = np.nan
            guess = _guess_from_coarse(p_c.reshape(ys_c.size, xs_c.size, N_PARAMS), xs, ys, c)
        params, zncc, status, iterations = _solve_grid(xs, ys, valid, guess, seeds, **solve)
    finally:
        nb.set_num_threads(threads_before)

    good = status == OK
    params[~good] = np.nan
    zncc_out = np.where(good, zncc, np.nan)
    shape2 = (nyg, nxg)
    coords = {
        "y": ("y", ys, {"units": "px", "long_name": "row of the subset centre (pixel index)"}),
        "x": ("x", xs, {"units": "px", "long_name": "column of the subset centre (pixel index)"}),
    }
    dims = ("y", "x")
    data_vars = {
        "u": (dims, params[:, 0].reshape(shape2), {"units": "px", "long_name": "displacement along x (columns)"}),
        "v": (dims, params[:, 3].reshape(shape2), {"units": "px", "long_name": "displacement along y (rows)"}),
        "du_dx": (dims, params[:, 1].reshape(shape2), {"units": "1", "long_name": "du/dx from the subset shape function"}),
        "du_dy": (dims, params[:, 2].reshape(shape2), {"units": "1", "long_name": "du/dy from the subset shape function"}),
        "dv_dx": (dims, params[:, 4].reshape(shape2), {"units": "1", "long_name": "dv/dx from the subset shape function"}),
        "dv_dy": (dims, params[:, 5].reshape(shape2), {"units": "1", "long_name": "dv/dy from the subset shape function"}),
        "correlation": (dims, zncc_out.reshape(shape2), {"units": "1", "long_name": "zero-normalised cross-correlation (1 - ZNSSD/2)"}),
        "converged": (dims, good.reshape(shape2).astype(np.int8), {"units": "1", "long_name": "1 where the subset was correlated"}),
        "iterations": (dims, iterations.reshape(shape2), {"units": "1", "long_name": "Gauss-Newton iterations of the last attempt"}),
        "flag": (dims, status.reshape(shape2), {
            "units": "1", "long_name": "correlation status",
            "flag_values": np.arange(9, dtype=np.int8), "flag_meanings": FLAG_MEANINGS,
        }),
    }
    if shape_order == 0:
        for name in ("du_dx", "du_dy", "dv_dx", "dv_dy"):
            del data_vars[name]
    if shape_order == 2:
        for j in range(6, N_PARAMS):
            name = _PARAM_NAMES[j]
            data_vars[name] = (dims, params[:, j].reshape(shape2), {
                "units": "px-1", "long_name": f"{name} from the quadratic subset shape function"})
    attrs = {
        "subset_radius_px": radius,
        "step_px": step,
        "subset_shape": shape,
        "shape_order": int(shape_order),
        "interpolation": interpolation,
        "criterion": "ZNSSD, inverse-compositional Gauss-Newton",
        "min_correlation": float(min_correlation),
        "tolerance_px": float(tolerance),
        "n_correlated": int(good.sum()),
    }
    return xr.Dataset(data_vars, coords=coords, attrs=attrs)


def _solve_grid(xs, ys, valid, guess, seeds, *, kernel_args, ref, cur, radius,
                search_radius, n_seeds, max_seeds, max_failed_seeds, batch_size, n_threads,
                textured):
    """Solve every valid point of the grid ``xs × ys``; flat result arrays.

    ``guess`` (ny, nx, 6) warm-starts all points with a finite guess in parallel;
    the rest grows from them and from FFT seeds by reliability-guided propagation.
    """
    nyg, nxg = ys.size, xs.size
    npts = nxg * nyg
    args = (*kernel_args[:6], xs, ys, *kernel_args[8:])
    params = np.zeros((npts, N_PARAMS))
    zncc = np.full(npts, np.nan)
    status = np.full(npts, NOT_REACHED, dtype=np.int8)
    status[~valid.ravel()] = OUTSIDE_ROI
    iterations = np.zeros(npts, dtype=np.int32)
    state = np.where(valid.ravel(), PENDING, INVALID).astype(np.int8)
    attempts = np.zeros(npts, dtype=np.int32)
    max_attempts = 3
    if not textured:
        status[valid.ravel()] = LOW_TEXTURE
        return params, zncc, status, iterations
    if guess is not None:
        g_all = guess.reshape(npts, N_PARAMS)
        finite = np.all(np.isfinite(g_all[:, [0, 3]]), axis=1) & (state == PENDING)
        pts = np.flatnonzero(finite).astype(np.int64)
        if pts.size:
            g = np.nan_to_num(g_all[pts])
            solve_points(*args, pts, g, params, zncc, status, iterations, n_threads)
            ok = status[pts] == OK
            state[pts[ok]] = SOLVED
            attempts[pts] = 1
        propagate(*args, state, attempts, params, zncc, status, iterations,
                  batch_size, max_attempts, n_threads)
    seed_list = _seed_indices(seeds, xs, ys, valid, n_seeds)
    n_placed = 0
    failed_in_a_row = 0
    while n_placed < max_seeds and failed_in_a_row < max_failed_seeds:
        pending = (state == PENDING) & (attempts == 0)
        if not pending.any():
            break
        if not seed_list:
            seed_list = _seed_indices(None, xs, ys, pending.reshape(nyg, nxg), 1)
            if not seed_list:
                break
        new = [s for s in seed_list if state[s] == PENDING]
        seed_list = []
        if not new:
            continue
        n_placed += len(new)
        guesses = np.zeros((len(new), N_PARAMS))
        for i, s in enumerate(new):
            iy, ix = divmod(s, nxg)
            u, v, _ = integer_displacement(
                ref.image, cur.image, int(xs[ix]), int(ys[iy]), radius, search_radius
            )
            guesses[i, 0] = u
            guesses[i, 3] = v
        pts = np.asarray(new, dtype=np.int64)
        solve_points(*args, pts, guesses, params, zncc, status, iterations, n_threads)
        attempts[pts] += 1
        ok = status[pts] == OK
        state[pts[ok]] = SOLVED
        failed_in_a_row = 0 if ok.any() else failed_in_a_row + 1
        # a failed seed is not retried from the FFT guess; propagation may still
        # reach it from a neighbour
        propagate(*args, state, attempts, params, zncc, status, iterations,
                  batch_size, max_attempts, n_threads)
    return params, zncc, status, iterations


def _guess_from_coarse(p_c: np.ndarray, xs: np.ndarray, ys: np.ndarray, c: int) -> np.ndarray:
    """Warp guesses on the full grid from the nearest point of the coarse grid.

    The coarse point's translation is carried to the fine point with its own
    gradient (``u + u_x Δx + u_y Δy``); NaN where that coarse point failed.
    """
    iy = np.arange(ys.size)
    ix = np.arange(xs.size)
    iyc = np.clip(np.rint(iy / c).astype(int), 0, p_c.shape[0] - 1)
    ixc = np.clip(np.rint(ix / c).astype(int), 0, p_c.shape[1] - 1)
    near = p_c[np.ix_(iyc, ixc)]  # (ny, nx, N_PARAMS)
    dx = np.broadcast_to((xs - xs[::c][ixc]).astype(float)[None, :], near.shape[:2])
    dy = np.broadcast_to((ys - ys[::c][iyc]).astype(float)[:, None], near.shape[:2])
    # the same Taylor shift as `shift_warp`, vectorised over the grid
    q = [near[..., j] for j in range(N_PARAMS)]
    hx2, hy2, xy = 0.5 * dx * dx, 0.5 * dy * dy, dx * dy
    out = near.copy()
    out[..., 0] = q[0] + q[1] * dx + q[2] * dy + q[6] * hx2 + q[7] * xy + q[8] * hy2
    out[..., 3] = q[3] + q[4] * dx + q[5] * dy + q[9] * hx2 + q[10] * xy + q[11] * hy2
    out[..., 1] = q[1] + q[6] * dx + q[7] * dy
    out[..., 2] = q[2] + q[7] * dx + q[8] * dy
    out[..., 4] = q[4] + q[9] * dx + q[10] * dy
    out[..., 5] = q[5] + q[10] * dx + q[11] * dy
    return out


def step_of(coords: np.ndarray) -> int:
    """Grid spacing of a coordinate vector (1 for a single point)."""
    return int(coords[1] - coords[0]) if coords.size > 1 else 1


def _seed_indices(
    seeds: Sequence[tuple[float, float]] | None,
    xs: np.ndarray,
    ys: np.ndarray,
    valid: np.ndarray,
    n_seeds: int,
) -> list[int]:
    """Flat grid indices of the seeds (given in px, or spread over ``valid``)."""
    if seeds is None:
        return choose_seed_points(valid, n_seeds)
    out = []
    for k, seed in enumerate(seeds):
        try:
            sx, sy = (float(c) for c in seed)
        except (TypeError, ValueError):
            raise ValueError(f"`seeds[{k}]` must be an (x, y) pair in px, got {seed!r}") from None
        ix = int(np.argmin(np.abs(xs - sx)))
        iy = int(np.argmin(np.abs(ys - sy)))
        if not (xs[0] - step_of(xs) <= sx <= xs[-1] + step_of(xs)) or not (
            ys[0] - step_of(ys) <= sy <= ys[-1] + step_of(ys)
        ):
            raise ValueError(f"`seeds[{k}]` = {seed} lies outside the subset grid")
        if valid[iy, ix]:
            out.append(iy * xs.size + ix)
    return out
