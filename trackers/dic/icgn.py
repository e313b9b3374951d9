"""Inverse-compositional Gauss–Newton (IC-GN) solver for one subset, in numba.

Criterion: zero-normalised sum of squared differences (ZNSSD) between the reference
subset ``f`` and the deformed image ``g`` sampled at the warped subset points,

    C = Σ [ (f − f̄)/Δf − (g(W(ξ; p)) − ḡ)/Δg ]²,   ZNCC = 1 − C/2,

with ``Δf = sqrt(Σ (f − f̄)²)``. The warp is first order (affine), parameters
``p = (u, u_x, u_y, v, v_x, v_y)`` for ``x' = x + u + u_x ξ + u_y η`` and
``y' = y + v + v_x ξ + v_y η`` (``ξ, η`` offsets from the subset centre, px); order 0
keeps only ``u, v``. In the inverse-compositional form the steepest-descent images
``J = ∇f ∂W/∂p`` and the Hessian ``H = Σ JᵀJ`` belong to the reference subset and are
computed once; each iteration costs one pass over the subset: interpolation of ``g``
and the sums ``Σg, Σg², Σ J g, Σ f̃ g``, from which the right-hand side follows as
``b = Σ J f̃ − (Δf/Δg)(Σ J g − ḡ Σ J)`` without storing ``g``. The update
``W(p) ← W(p) ∘ W(Δp)⁻¹`` uses ``Δp = −H⁻¹ b``.

Status codes are the ``flag`` values of :func:`trackers.dic.engine.correlate`.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from .bspline import eval_cubic, eval_quintic

__all__ = ["FLAG_MEANINGS", "N_PARAMS", "solve_subset", "solve_subset2", "solve_points"]

OK = 0
OUTSIDE_ROI = 1
TOO_FEW_POINTS = 2
LOW_TEXTURE = 3
SINGULAR = 4
LEFT_IMAGE = 5
NOT_CONVERGED = 6
LOW_CORRELATION = 7
NOT_REACHED = 8

FLAG_MEANINGS = (
    "ok outside_roi too_few_points low_texture singular_hessian left_image "
    "not_converged low_correlation not_reached"
)


@nb.njit(cache=True, fastmath=True)
def _cholesky(H, L, n):
    """Cholesky factor of the leading ``n × n`` block; False if not positive definite."""
    scale = 0.0
    for i in range(n):
        scale = max(scale, H[i, i])
    if not scale > 0.0:
        return False
    for i in range(n):
        for j in range(i + 1):
            s = H[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            if i == j:
                if s <= 1e-12 * scale:
                    return False
                L[i, i] = math.sqrt(s)
            else:
                L[i, j] = s / L[j, j]
    return True


@nb.njit(cache=True, fastmath=True)
def _cho_solve(L, b, x, n):
    """Solve ``L Lᵀ x = b`` for the leading ``n`` unknowns."""
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * x[k]
        x[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, n):
            s -= L[k, i] * x[k]
        x[i] = s / L[i, i]


@nb.njit(cache=True, fastmath=True, inline="always")
def _gather_subset(ref, grad_x, grad_y, roi, cx, cy, off_x, off_y, ws_f, ws_gx, ws_gy, ws_dx, ws_dy):
    """Copy the subset's ROI pixels (grey value, gradient, offset) into the work arrays;
    returns their number and the largest offset [px]. Shared by both shape orders."""
    rows, cols = ref.shape
    n = 0
    rmax = 0.0
    for k in range(off_x.size):
        x = cx + off_x[k]
        y = cy + off_y[k]
        if 0 <= x < cols and 0 <= y < rows and roi[y, x]:
            ws_f[n] = ref[y, x]
            ws_gx[n] = grad_x[y, x]
            ws_gy[n] = grad_y[y, x]
            ws_dx[n] = off_x[k]
            ws_dy[n] = off_y[k]
            rmax = max(rmax, abs(off_x[k]), abs(off_y[k]))
            n += 1
    return n, rmax


@nb.njit(cache=True, fastmath=True, inline="always")
def _zero_mean(values, n):
    """Subtract the mean of ``values[:n]`` in place; returns the sum of squares left."""
    mean = 0.0
    for k in range(n):
        mean += values[k]
    mean /= n
    squares = 0.0
    for k in range(n):
        values[k] -= mean
        squares += values[k] * values[k]
    return squares


@nb.njit(cache=True, fastmath=True)
def solve_subset(
    ref, grad_x, grad_y, roi, coef, order, cx, cy, off_x, off_y, min_points,
    min_variance, p, shape_order, max_iterations, tolerance,
    ws_f, ws_gx, ws_gy, ws_dx, ws_dy, H, L, sums, b, dp,
):
    """Correlate the subset centred on pixel ``(cx, cy)``; ``p`` (6,) is updated in place.

    Parameters
    ----------
    ref, grad_x, grad_y : 2-D float64
        Reference image and its spline gradient at the pixel centres.
    roi : 2-D bool
        Pixels that belong to the material; others are left out of the subset.
    coef : 2-D float64
        Padded spline coefficients of the deformed image.
    off_x, off_y : 1-D int64
        Pixel offsets of the subset template (circle or square).
    min_points : int
        Fewest ROI pixels a subset may keep.
    min_variance : float
        Smallest admissible grey-value variance of the subset (texture test).
    p : 1-D float64 (6,)
        Initial guess, overwritten by the solution.
    ws_*, H, L, sums, b, dp : work arrays, so that nothing is allocated per subset.

    Returns
    -------
    status : int
    zncc : float
    iterations : int
    """
    rows, cols = ref.shape
    n, rmax = _gather_subset(ref, grad_x, grad_y, roi, cx, cy, off_x, off_y,
                             ws_f, ws_gx, ws_gy, ws_dx, ws_dy)
    if n < min_points:
        return TOO_FEW_POINTS, np.nan, 0
    df2 = _zero_mean(ws_f, n)
    if df2 < min_variance * n:
        return LOW_TEXTURE, np.nan, 0
    df = math.sqrt(df2)

    npar = 6 if shape_order == 1 else 2
    for i in range(6):
        for j in range(6):
            H[i, j] = 0.0
    for i in range(12):
        sums[i] = 0.0
    # Hessian Σ JᵀJ, Σ J f̃ (sums[0:6]) and Σ J (sums[6:12]) of the reference subset,
    # accumulated in scalars so that they stay in registers
    if shape_order == 1:
        h00 = h10 = h11 = h20 = h21 = h22 = 0.0
        h30 = h31 = h32 = h33 = 0.0
        h40 = h41 = h42 = h43 = h44 = 0.0
        h50 = h51 = h52 = h53 = h54 = h55 = 0.0
        b0 = b1 = b2 = b3 = b4 = b5 = 0.0
        c0 = c1 = c2 = c3 = c4 = c5 = 0.0
        for k in range(n):
            gx = ws_gx[k]
            gy = ws_gy[k]
            dx = ws_dx[k]
            dy = ws_dy[k]
            f = ws_f[k]
            j0 = gx
            j1 = gx * dx
            j2 = gx * dy
            j3 = gy
            j4 = gy * dx
            j5 = gy * dy
            h00 += j0 * j0
            h10 += j1 * j0
            h11 += j1 * j1
            h20 += j2 * j0
            h21 += j2 * j1
            h22 += j2 * j2
            h30 += j3 * j0
            h31 += j3 * j1
            h32 += j3 * j2
            h33 += j3 * j3
            h40 += j4 * j0
            h41 += j4 * j1
            h42 += j4 * j2
            h43 += j4 * j3
            h44 += j4 * j4
            h50 += j5 * j0
            h51 += j5 * j1
            h52 += j5 * j2
            h53 += j5 * j3
            h54 += j5 * j4
            h55 += j5 * j5
            b0 += j0 * f
            b1 += j1 * f
            b2 += j2 * f
            b3 += j3 * f
            b4 += j4 * f
            b5 += j5 * f
            c0 += j0
            c1 += j1
            c2 += j2
            c3 += j3
            c4 += j4
            c5 += j5
        H[0, 0] = h00
        H[1, 0] = h10
        H[1, 1] = h11
        H[2, 0] = h20
        H[2, 1] = h21
        H[2, 2] = h22
        H[3, 0] = h30
        H[3, 1] = h31
        H[3, 2] = h32
        H[3, 3] = h33
        H[4, 0] = h40
        H[4, 1] = h41
        H[4, 2] = h42
        H[4, 3] = h43
        H[4, 4] = h44
        H[5, 0] = h50
        H[5, 1] = h51
        H[5, 2] = h52
        H[5, 3] = h53
        H[5, 4] = h54
        H[5, 5] = h55
        sums[0] = b0
        sums[1] = b1
        sums[2] = b2
        sums[3] = b3
        sums[4] = b4
        sums[5] = b5
        sums[6] = c0
        sums[7] = c1
        sums[8] = c2
        sums[9] = c3
        sums[10] = c4
        sums[11] = c5
    else:
        # translation only: parameters (u, v) stored at indices 0 and 1
        h00 = h10 = h11 = 0.0
        b0 = b1 = c0 = c1 = 0.0
        for k in range(n):
            gx = ws_gx[k]
            gy = ws_gy[k]
            f = ws_f[k]
            h00 += gx * gx
            h10 += gy * gx
            h11 += gy * gy
            b0 += gx * f
            b1 += gy * f
            c0 += gx
            c1 += gy
        H[0, 0] = h00
        H[1, 0] = h10
        H[1, 1] = h11
        sums[0] = b0
        sums[1] = b1
        sums[6] = c0
        sums[7] = c1
    for i in range(npar):
        for j in range(i):
            H[j, i] = H[i, j]
    if not _cholesky(H, L, npar):
        return SINGULAR, np.nan, 0

    tol2 = tolerance * tolerance
    zncc = np.nan
    for it in range(1, max_iterations + 1):
        u = p[0]
        a11 = 1.0 + p[1]
        a12 = p[2]
        v = p[3]
        a21 = p[4]
        a22 = 1.0 + p[5]
        # an affine map reaches its extremes at the corners of the bounding square
        for sx in (-rmax, rmax):
            for sy in (-rmax, rmax):
                xw = cx + u + a11 * sx + a12 * sy
                yw = cy + v + a21 * sx + a22 * sy
                # the spline is defined to half a pixel beyond the outer pixel centres
                if not (-0.5 <= xw <= cols - 0.5 and -0.5 <= yw <= rows - 0.5):
                    return LEFT_IMAGE, np.nan, it
        xc = cx + u
        yc = cy + v
        sg = 0.0
        sgg = 0.0
        sfg = 0.0
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        s3 = 0.0
        s4 = 0.0
        s5 = 0.0
        for k in range(n):
            dx = ws_dx[k]
            dy = ws_dy[k]
            xw = xc + a11 * dx + a12 * dy
            yw = yc + a21 * dx + a22 * dy
            if order == 3:
                g = eval_cubic(coef, xw, yw)
            else:
                g = eval_quintic(coef, xw, yw)
            sg += g
            sgg += g * g
            sfg += ws_f[k] * g
            gxg = ws_gx[k] * g
            gyg = ws_gy[k] * g
            s0 += gxg
            s3 += gyg
            if shape_order == 1:
                s1 += gxg * dx
                s2 += gxg * dy
                s4 += gyg * dx
                s5 += gyg * dy
        gmean = sg / n
        dg2 = sgg - n * gmean * gmean
        if not dg2 > 1e-12 * df2:
            return LOW_TEXTURE, np.nan, it
        dg = math.sqrt(dg2)
        zncc = sfg / (df * dg)
        ratio = df / dg
        if shape_order == 1:
            b[0] = sums[0] - ratio * (s0 - gmean * sums[6])
            b[1] = sums[1] - ratio * (s1 - gmean * sums[7])
            b[2] = sums[2] - ratio * (s2 - gmean * sums[8])
            b[3] = sums[3] - ratio * (s3 - gmean * sums[9])
            b[4] = sums[4] - ratio * (s4 - gmean * sums[10])
            b[5] = sums[5] - ratio * (s5 - gmean * sums[11])
            _cho_solve(L, b, dp, 6)
            du = -dp[0]
            dux = -dp[1]
            duy = -dp[2]
            dv = -dp[3]
            dvx = -dp[4]
            dvy = -dp[5]
        else:
            b[0] = sums[0] - ratio * (s0 - gmean * sums[6])
            b[1] = sums[1] - ratio * (s3 - gmean * sums[7])
            _cho_solve(L, b, dp, 2)
            du = -dp[0]
            dv = -dp[1]
            dux = 0.0
            duy = 0.0
            dvx = 0.0
            dvy = 0.0
        # W(p) ← W(p) ∘ W(Δp)⁻¹ with W(Δp) = [[1+dux, duy, du], [dvx, 1+dvy, dv]]
        d11 = 1.0 + dux
        d12 = duy
        d21 = dvx
        d22 = 1.0 + dvy
        det = d11 * d22 - d12 * d21
        if not abs(det) > 1e-12:
            return SINGULAR, np.nan, it
        i11 = d22 / det
        i12 = -d12 / det
        i21 = -d21 / det
        i22 = d11 / det
        ti = -(i11 * du + i12 * dv)
        tj = -(i21 * du + i22 * dv)
        n11 = a11 * i11 + a12 * i21
        n12 = a11 * i12 + a12 * i22
        n21 = a21 * i11 + a22 * i21
        n22 = a21 * i12 + a22 * i22
        p[0] = u + a11 * ti + a12 * tj
        p[3] = v + a21 * ti + a22 * tj
        p[1] = n11 - 1.0
        p[2] = n12
        p[4] = n21
        p[5] = n22 - 1.0
        step2 = du * du + dv * dv + rmax * rmax * (dux * dux + duy * duy + dvx * dvx + dvy * dvy)
        if step2 < tol2:
            return OK, zncc, it
        if not math.isfinite(step2):
            return NOT_CONVERGED, np.nan, it
    return NOT_CONVERGED, zncc, max_iterations


#: number of warp parameters stored per point: (u, u_x, u_y, v, v_x, v_y) followed by
#: the second-order terms (u_xx, u_xy, u_yy, v_xx, v_xy, v_yy), zero for orders 0 and 1
N_PARAMS = 12


@nb.njit(cache=True, fastmath=True)
def _warp_matrix(p, M):
    """6 × 6 matrix of the second-order warp acting on ``(ξ², ξη, η², ξ, η, 1)``.

    Rows give ``(ξ'², ξ'η', η'², ξ', η', 1)`` truncated at second order, so that
    composing and inverting warps reduces to matrix products and inverses.
    """
    u = p[0]
    a = 1.0 + p[1]
    b = p[2]
    v = p[3]
    c = p[4]
    d = 1.0 + p[5]
    uxx = p[6]
    uxy = p[7]
    uyy = p[8]
    vxx = p[9]
    vxy = p[10]
    vyy = p[11]
    M[0, 0] = a * a + u * uxx
    M[0, 1] = 2.0 * a * b + 2.0 * u * uxy
    M[0, 2] = b * b + u * uyy
    M[0, 3] = 2.0 * u * a
    M[0, 4] = 2.0 * u * b
    M[0, 5] = u * u
    M[1, 0] = a * c + 0.5 * (u * vxx + v * uxx)
    M[1, 1] = a * d + b * c + u * vxy + v * uxy
    M[1, 2] = b * d + 0.5 * (u * vyy + v * uyy)
    M[1, 3] = u * c + v * a
    M[1, 4] = u * d + v * b
    M[1, 5] = u * v
    M[2, 0] = c * c + v * vxx
    M[2, 1] = 2.0 * c * d + 2.0 * v * vxy
    M[2, 2] = d * d + v * vyy
    M[2, 3] = 2.0 * v * c
    M[2, 4] = 2.0 * v * d
    M[2, 5] = v * v
    M[3, 0] = 0.5 * uxx
    M[3, 1] = uxy
    M[3, 2] = 0.5 * uyy
    M[3, 3] = a
    M[3, 4] = b
    M[3, 5] = u
    M[4, 0] = 0.5 * vxx
    M[4, 1] = vxy
    M[4, 2] = 0.5 * vyy
    M[4, 3] = c
    M[4, 4] = d
    M[4, 5] = v
    for j in range(5):
        M[5, j] = 0.0
    M[5, 5] = 1.0


@nb.njit(cache=True, fastmath=True)
def _invert6(A, inv, work):
    """Inverse of a 6 × 6 matrix by Gauss–Jordan elimination with partial pivoting."""
    n = 6
    for i in range(n):
        for j in range(n):
            work[i, j] = A[i, j]
            inv[i, j] = 1.0 if i == j else 0.0
    for col in range(n):
        piv = col
        best = abs(work[col, col])
        for r in range(col + 1, n):
            if abs(work[r, col]) > best:
                best = abs(work[r, col])
                piv = r
        if not best > 1e-14:
            return False
        if piv != col:
            for j in range(n):
                work[col, j], work[piv, j] = work[piv, j], work[col, j]
                inv[col, j], inv[piv, j] = inv[piv, j], inv[col, j]
        scale = 1.0 / work[col, col]
        for j in range(n):
            work[col, j] *= scale
            inv[col, j] *= scale
        for r in range(n):
            if r != col:
                fac = work[r, col]
                if fac != 0.0:
                    for j in range(n):
                        work[r, j] -= fac * work[col, j]
                        inv[r, j] -= fac * inv[col, j]
    return True


@nb.njit(cache=True, fastmath=True)
def solve_subset2(
    ref, grad_x, grad_y, roi, coef, order, cx, cy, off_x, off_y, min_points,
    min_variance, p, max_iterations, tolerance,
    ws_f, ws_gx, ws_gy, ws_dx, ws_dy, H, L, sums, b, dp, M1, M2, M3, M4,
):
    """Second-order (quadratic) shape function version of :func:`solve_subset`.

    Parameters ``p`` (12,) as described at :data:`N_PARAMS`. Steepest-descent images
    ``J = [f_x, f_x ξ, f_x η, f_y, f_y ξ, f_y η, ½ f_x ξ², f_x ξη, ½ f_x η²,
    ½ f_y ξ², f_y ξη, ½ f_y η²]``; the update ``W(p) ∘ W(Δp)⁻¹`` is the product of
    the 6 × 6 warp matrices (:func:`_warp_matrix`). ``M1 … M4`` are 6 × 6 work arrays,
    ``H, L`` 12 × 12, ``sums`` (24,), ``b, dp`` (12,).
    """
    rows, cols = ref.shape
    n, rmax = _gather_subset(ref, grad_x, grad_y, roi, cx, cy, off_x, off_y,
                             ws_f, ws_gx, ws_gy, ws_dx, ws_dy)
    if n < min_points:
        return TOO_FEW_POINTS, np.nan, 0
    df2 = _zero_mean(ws_f, n)
    if df2 < min_variance * n:
        return LOW_TEXTURE, np.nan, 0
    df = math.sqrt(df2)
    npar = N_PARAMS
    for i in range(npar):
        for j in range(npar):
            H[i, j] = 0.0
    for i in range(2 * npar):
        sums[i] = 0.0
    jv = b  # reuse as the per-point J vector while building H
    for k in range(n):
        gx = ws_gx[k]
        gy = ws_gy[k]
        dx = ws_dx[k]
        dy = ws_dy[k]
        f = ws_f[k]
        jv[0] = gx
        jv[1] = gx * dx
        jv[2] = gx * dy
        jv[3] = gy
        jv[4] = gy * dx
        jv[5] = gy * dy
        jv[6] = 0.5 * gx * dx * dx
        jv[7] = gx * dx * dy
        jv[8] = 0.5 * gx * dy * dy
        jv[9] = 0.5 * gy * dx * dx
        jv[10] = gy * dx * dy
        jv[11] = 0.5 * gy * dy * dy
        for i in range(npar):
            ji = jv[i]
            sums[i] += ji * f
            sums[npar + i] += ji
            for j in range(i + 1):
                H[i, j] += ji * jv[j]
    for i in range(npar):
        for j in range(i):
            H[j, i] = H[i, j]
    if not _cholesky(H, L, npar):
        return SINGULAR, np.nan, 0
    tol2 = tolerance * tolerance
    r2 = rmax * rmax
    zncc = np.nan
    sg_j = dp  # Σ J g per iteration, overwritten by the solve afterwards
    for it in range(1, max_iterations + 1):
        u = p[0]
        a11 = 1.0 + p[1]
        a12 = p[2]
        v = p[3]
        a21 = p[4]
        a22 = 1.0 + p[5]
        huxx = 0.5 * p[6]
        uxy = p[7]
        huyy = 0.5 * p[8]
        hvxx = 0.5 * p[9]
        vxy = p[10]
        hvyy = 0.5 * p[11]
        sg = 0.0
        sgg = 0.0
        sfg = 0.0
        for i in range(npar):
            sg_j[i] = 0.0
        for k in range(n):
            dx = ws_dx[k]
            dy = ws_dy[k]
            xw = cx + u + a11 * dx + a12 * dy + huxx * dx * dx + uxy * dx * dy + huyy * dy * dy
            yw = cy + v + a21 * dx + a22 * dy + hvxx * dx * dx + vxy * dx * dy + hvyy * dy * dy
            if not (-0.5 <= xw <= cols - 0.5 and -0.5 <= yw <= rows - 0.5):
                return LEFT_IMAGE, np.nan, it
            if order == 3:
                g = eval_cubic(coef, xw, yw)
            else:
                g = eval_quintic(coef, xw, yw)
            sg += g
            sgg += g * g
            sfg += ws_f[k] * g
            gxg = ws_gx[k] * g
            gyg = ws_gy[k] * g
            sg_j[0] += gxg
            sg_j[1] += gxg * dx
            sg_j[2] += gxg * dy
            sg_j[3] += gyg
            sg_j[4] += gyg * dx
            sg_j[5] += gyg * dy
            sg_j[6] += 0.5 * gxg * dx * dx
            sg_j[7] += gxg * dx * dy
            sg_j[8] += 0.5 * gxg * dy * dy
            sg_j[9] += 0.5 * gyg * dx * dx
            sg_j[10] += gyg * dx * dy
            sg_j[11] += 0.5 * gyg * dy * dy
        gmean = sg / n
        dg2 = sgg - n * gmean * gmean
        if not dg2 > 1e-12 * df2:
            return LOW_TEXTURE, np.nan, it
        dg = math.sqrt(dg2)
        zncc = sfg / (df * dg)
        ratio = df / dg
        for i in range(npar):
            b[i] = sums[i] - ratio * (sg_j[i] - gmean * sums[npar + i])
        _cho_solve(L, b, dp, npar)
        for i in range(npar):
            dp[i] = -dp[i]
        # W(p) ← W(p) ∘ W(Δp)⁻¹ as 6 × 6 matrices
        _warp_matrix(dp, M1)
        if not _invert6(M1, M2, M3):
            return SINGULAR, np.nan, it
        _warp_matrix(p, M1)
        for i in range(6):
            for j in range(6):
                acc = 0.0
                for m in range(6):
                    acc += M1[i, m] * M2[m, j]
                M4[i, j] = acc
        p[0] = M4[3, 5]
        p[1] = M4[3, 3] - 1.0
        p[2] = M4[3, 4]
        p[6] = 2.0 * M4[3, 0]
        p[7] = M4[3, 1]
        p[8] = 2.0 * M4[3, 2]
        p[3] = M4[4, 5]
        p[4] = M4[4, 3]
        p[5] = M4[4, 4] - 1.0
        p[9] = 2.0 * M4[4, 0]
        p[10] = M4[4, 1]
        p[11] = 2.0 * M4[4, 2]
        step2 = dp[0] * dp[0] + dp[3] * dp[3]
        step2 += r2 * (dp[1] * dp[1] + dp[2] * dp[2] + dp[4] * dp[4] + dp[5] * dp[5])
        q = 0.25 * r2 * r2
        for i in range(6, 12):
            step2 += q * dp[i] * dp[i]
        if step2 < tol2:
            return OK, zncc, it
        if not math.isfinite(step2):
            return NOT_CONVERGED, np.nan, it
    return NOT_CONVERGED, zncc, max_iterations


@nb.njit(cache=True, parallel=True)
def solve_points(
    ref, grad_x, grad_y, roi, coef, order, centres_x, centres_y, off_x, off_y,
    min_points, min_variance, shape_order, max_iterations, tolerance, min_correlation,
    points, guesses, params, zncc, status, iterations, n_threads,
):
    """Solve the listed grid points in parallel.

    ``points`` holds flat grid indices, ``guesses[i]`` the initial warp of
    ``points[i]``; results go to ``params[point]``, ``zncc[point]``,
    ``status[point]`` and ``iterations[point]``.
    """
    npts = points.size
    nblocks = min(npts, 8 * n_threads)
    m = off_x.size
    nxg = centres_x.size
    for blk in nb.prange(nblocks):
        ws_f = np.empty(m)
        ws_gx = np.empty(m)
        ws_gy = np.empty(m)
        ws_dx = np.empty(m)
        ws_dy = np.empty(m)
        H = np.zeros((N_PARAMS, N_PARAMS))
        L = np.zeros((N_PARAMS, N_PARAMS))
        sums = np.zeros(2 * N_PARAMS)
        b = np.zeros(N_PARAMS)
        dp = np.zeros(N_PARAMS)
        M1 = np.zeros((6, 6))
        M2 = np.zeros((6, 6))
        M3 = np.zeros((6, 6))
        M4 = np.zeros((6, 6))
        p = np.empty(N_PARAMS)
        for i in range(blk, npts, nblocks):
            idx = points[i]
            iy = idx // nxg
            ix = idx - iy * nxg
            for j in range(N_PARAMS):
                p[j] = guesses[i, j]
            if shape_order == 2:
                st, c, its = solve_subset2(
                    ref, grad_x, grad_y, roi, coef, order, centres_x[ix], centres_y[iy],
                    off_x, off_y, min_points, min_variance, p, max_iterations, tolerance,
                    ws_f, ws_gx, ws_gy, ws_dx, ws_dy, H, L, sums, b, dp, M1, M2, M3, M4,
                )
            else:
                for j in range(6, N_PARAMS):
                    p[j] = 0.0
                st, c, its = solve_subset(
                    ref, grad_x, grad_y, roi, coef, order, centres_x[ix], centres_y[iy],
                    off_x, off_y, min_points, min_variance, p, shape_order,
                    max_iterations, tolerance, ws_f, ws_gx, ws_gy, ws_dx, ws_dy, H, L,
                    sums, b, dp,
                )
            if st == OK and not c >= min_correlation:
                st = LOW_CORRELATION
            status[idx] = st
            zncc[idx] = c
            iterations[idx] = its
            for j in range(N_PARAMS):
                params[idx, j] = p[j]
