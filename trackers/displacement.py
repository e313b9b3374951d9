"""Total Lagrangian displacement from frame-to-frame increments (as in Ncorr).

Increment ``k`` (images ``k−1 → k``) is measured on the subset grid of image ``k−1``,
i.e. at the current positions of the material. A material point that started at the
reference grid node ``X`` is at ``x = X + U_{k−1}(X)`` in image ``k−1``, so

    U_k(X) = U_{k−1}(X) + u_k(X + U_{k−1}(X)),

with ``u_k`` interpolated bilinearly between the grid nodes (NaN if any node with a
non-zero weight is NaN, or if the point has left the grid: nothing is extrapolated).

Error growth
------------
Two sources. (1) Interpolation: bilinear interpolation of a smooth increment errs by
at most ``h²/8 · max|∂²u_k|`` for grid spacing ``h``; summed over the increments this is
bounded by ``h²/8`` times the curvature of the *total* displacement, independent of the
number of increments ``N``. (2) Correlation noise: independent errors of standard
deviation ``σ`` per increment add up like a random walk, ``σ √N``. Frame-to-frame
correlation at 1 ms therefore trades a small, bounded interpolation error for a noise
that grows as ``√N``; ``tests/trackers/test_displacement.py`` measures both.
"""

from __future__ import annotations

import numba as nb
import numpy as np
import xarray as xr

__all__ = ["interpolate_bilinear", "accumulate_increment", "LagrangianAccumulator"]


@nb.njit(cache=True)
def _bilinear(values, x0, dx, y0, dy, xq, yq, out):
    ny, nx = values.shape
    for i in range(xq.size):
        fx = (xq[i] - x0) / dx
        fy = (yq[i] - y0) / dy
        if not (fx >= 0.0 and fy >= 0.0 and fx <= nx - 1 and fy <= ny - 1):
            out[i] = np.nan
            continue
        ix = min(int(fx), nx - 2) if nx > 1 else 0
        iy = min(int(fy), ny - 2) if ny > 1 else 0
        tx = fx - ix
        ty = fy - iy
        acc = 0.0
        bad = False
        for a in range(2):
            wy = ty if a == 1 else 1.0 - ty
            if wy == 0.0:
                continue
            for b in range(2):
                wx = tx if b == 1 else 1.0 - tx
                if wx == 0.0:
                    continue
                val = values[iy + a, ix + b]
                if not np.isfinite(val):
                    bad = True
                acc += wy * wx * val
        out[i] = np.nan if bad else acc


def interpolate_bilinear(
    values: np.ndarray, xs: np.ndarray, ys: np.ndarray, xq: np.ndarray, yq: np.ndarray
) -> np.ndarray:
    """Bilinear interpolation of ``values[y, x]`` on a regular grid at ``(xq, yq)``.

    NaN outside the grid and wherever a NaN node carries weight.
    """
    xs = np.asarray(xs, dtype=float)
    ys = np.asarray(ys, dtype=float)
    dx = float(xs[1] - xs[0]) if xs.size > 1 else 1.0
    dy = float(ys[1] - ys[0]) if ys.size > 1 else 1.0
    xq_b, yq_b = np.broadcast_arrays(np.asarray(xq, dtype=float), np.asarray(yq, dtype=float))
    out = np.empty(xq_b.size)
    _bilinear(
        np.ascontiguousarray(values, dtype=float), float(xs[0]), dx, float(ys[0]), dy,
        np.ascontiguousarray(xq_b).ravel(), np.ascontiguousarray(yq_b).ravel(), out,
    )
    return out.reshape(xq_b.shape)


def accumulate_increment(
    u_total: np.ndarray,
    v_total: np.ndarray,
    u_inc: np.ndarray,
    v_inc: np.ndarray,
    xs: np.ndarray,
    ys: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """One Lagrangian update ``U ← U + u_inc(X + U)`` on the grid ``xs, ys``.

    All arrays are ``[y, x]`` on the same grid and in the same length unit as the
    coordinates (px for :func:`~trackers.dic.correlate` results).
    """
    X, Y = np.meshgrid(np.asarray(xs, float), np.asarray(ys, float))
    xq = X + u_total
    yq = Y + v_total
    du = interpolate_bilinear(u_inc, xs, ys, xq, yq)
    dv = interpolate_bilinear(v_inc, xs, ys, xq, yq)
    return u_total + du, v_total + dv


class LagrangianAccumulator:
    """Running total displacement of the reference grid's material points.

    Parameters
    ----------
    xs, ys : ndarray
        Subset-grid coordinates [px] shared by every increment.

    Examples
    --------
    >>> import numpy as np
    >>> acc = LagrangianAccumulator(np.arange(0., 30, 3), np.arange(0., 30, 3))
    >>> for _ in range(3):
    ...     acc.add(np.full((10, 10), 0.5), np.zeros((10, 10)))
    >>> float(acc.u[5, 5])
    1.5
    """

    def __init__(self, xs: np.ndarray, ys: np.ndarray):
        self.xs = np.asarray(xs, dtype=float)
        self.ys = np.asarray(ys, dtype=float)
        self.u = np.zeros((self.ys.size, self.xs.size))
        self.v = np.zeros((self.ys.size, self.xs.size))
        self.n_increments = 0

    def add(self, u_inc: np.ndarray, v_inc: np.ndarray) -> None:
        """Add one increment measured on the grid of the previous image."""
        u_inc = np.asarray(u_inc, dtype=float)
        v_inc = np.asarray(v_inc, dtype=float)
        if u_inc.shape != self.u.shape or v_inc.shape != self.u.shape:
            raise ValueError(
                f"increments must have the grid shape {self.u.shape}, got {u_inc.shape} "
                f"and {v_inc.shape}"
            )
        self.u, self.v = accumulate_increment(self.u, self.v, u_inc, v_inc, self.xs, self.ys)
        self.n_increments += 1

    def restore(self, u: np.ndarray, v: np.ndarray, n_increments: int) -> None:
        """Continue from totals [px] saved after ``n_increments`` increments."""
        u, v = np.asarray(u, dtype=float), np.asarray(v, dtype=float)
        if u.shape != self.u.shape or v.shape != self.u.shape:
            raise ValueError(
                f"the saved totals are on a {u.shape} grid, this accumulator has "
                f"{self.u.shape}: different film, subset radius or step"
            )
        self.u, self.v, self.n_increments = u.copy(), v.copy(), int(n_increments)

    def add_result(self, result: xr.Dataset) -> None:
        """Add a :func:`~trackers.dic.correlate` result (``u``, ``v`` in px)."""
        self.add(result["u"].values, result["v"].values)

    def to_dataset(self) -> xr.Dataset:
        """``u_total``, ``v_total`` [px] on ``y, x`` [px]."""
        dims = ("y", "x")
        return xr.Dataset(
            {
                "u_total": (dims, self.u.copy(), {"units": "px", "long_name": "total Lagrangian displacement along x"}),
                "v_total": (dims, self.v.copy(), {"units": "px", "long_name": "total Lagrangian displacement along y"}),
            },
            coords={
                "y": ("y", self.ys, {"units": "px", "long_name": "row of the reference subset centre"}),
                "x": ("x", self.xs, {"units": "px", "long_name": "column of the reference subset centre"}),
            },
            attrs={"n_increments": self.n_increments},
        )
