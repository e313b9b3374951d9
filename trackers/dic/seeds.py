"""Integer-pixel starting guesses at seed points by FFT cross-correlation.

The Gauss–Newton iteration only converges from within about one pixel of the answer,
so each seed first gets an integer displacement from the peak of the normalised
cross-correlation between the square reference patch around the seed and a larger
search window of the deformed image (:func:`skimage.feature.match_template`, which
evaluates it with FFTs).
"""

from __future__ import annotations

import numpy as np
from skimage.feature import match_template

__all__ = ["integer_displacement", "choose_seed_points"]


def integer_displacement(
    reference: np.ndarray,
    deformed: np.ndarray,
    cx: int,
    cy: int,
    radius: int,
    search_radius: int,
) -> tuple[int, int, float]:
    """Integer displacement ``(u, v)`` [px] of the patch centred on ``(cx, cy)``.

    Parameters
    ----------
    reference, deformed : ndarray, shape (rows, cols)
    cx, cy : int
        Patch centre (column, row) in the reference [px].
    radius : int
        Half size of the square reference patch [px].
    search_radius : int
        Largest displacement searched along each axis [px] (clipped at the border).

    Returns
    -------
    u, v : int
        Displacement of the peak.
    peak : float
        Normalised cross-correlation at the peak, in [-1, 1].
    """
    rows, cols = reference.shape
    patch = reference[cy - radius : cy + radius + 1, cx - radius : cx + radius + 1]
    y0 = max(cy - radius - search_radius, 0)
    y1 = min(cy + radius + search_radius + 1, rows)
    x0 = max(cx - radius - search_radius, 0)
    x1 = min(cx + radius + search_radius + 1, cols)
    window = deformed[y0:y1, x0:x1]
    if window.shape[0] < patch.shape[0] or window.shape[1] < patch.shape[1]:
        return 0, 0, float("nan")
    if np.ptp(patch) == 0 or np.ptp(window) == 0:
        return 0, 0, float("nan")
    ncc = match_template(window, patch)
    iy, ix = np.unravel_index(int(np.nanargmax(ncc)), ncc.shape)
    # match position ix refers to the patch's top-left corner inside the window
    u = int(x0 + ix + radius - cx)
    v = int(y0 + iy + radius - cy)
    return u, v, float(ncc[iy, ix])


def choose_seed_points(valid: np.ndarray, n_seeds: int) -> list[int]:
    """Flat grid indices of up to ``n_seeds`` valid points spread over the grid.

    The grid's bounding box of valid points is split into about ``n_seeds`` tiles
    and the valid point closest to each tile centre is taken.
    """
    iy, ix = np.nonzero(valid)
    if iy.size == 0:
        return []
    ny, nx = valid.shape
    k = max(int(np.ceil(np.sqrt(n_seeds))), 1)
    ys = np.linspace(iy.min(), iy.max(), 2 * k + 1)[1::2]
    xs = np.linspace(ix.min(), ix.max(), 2 * k + 1)[1::2]
    chosen: list[int] = []
    for ty in ys:
        for tx in xs:
            j = int(np.argmin((iy - ty) ** 2 + (ix - tx) ** 2))
            idx = int(iy[j] * nx + ix[j])
            if idx not in chosen:
                chosen.append(idx)
    return chosen[:n_seeds] if n_seeds < len(chosen) else chosen
