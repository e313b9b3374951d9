"""Total Lagrangian displacement from increments: exactness and error growth."""

import numpy as np
import pytest

from pde_granular.virtual import render_speckles, speckle_pattern
from trackers.dic import correlate, subset_template
from trackers.displacement import LagrangianAccumulator, interpolate_bilinear

L = 150.0


def flow(x, y):
    """Stationary increment map (px per frame): the same Eulerian field every frame."""
    return 0.2 + 0.15 * np.sin(2 * np.pi * y / L), 0.1 * np.cos(2 * np.pi * x / L)


def test_bilinear_is_exact_for_linear_fields_and_nan_aware():
    xs = np.arange(0, 30, 3.0)
    ys = np.arange(0, 21, 3.0)
    X, Y = np.meshgrid(xs, ys)
    f = 2.0 + 0.3 * X - 0.1 * Y
    xq = np.array([1.1, 13.7, 26.9, 27.0, 28.0])
    yq = np.array([0.5, 10.2, 17.9, 18.0, 5.0])
    out = interpolate_bilinear(f, xs, ys, xq, yq)
    np.testing.assert_allclose(out[:4], 2.0 + 0.3 * xq[:4] - 0.1 * yq[:4], atol=1e-12)
    assert np.isnan(out[4])  # beyond the last node: no extrapolation
    g = f.copy()
    g[3, 4] = np.nan
    near = interpolate_bilinear(g, xs, ys, np.array([12.5, 12.0, 20.0]), np.array([9.5, 9.0, 3.0]))
    assert np.isnan(near[0]) and np.isnan(near[1]) and np.isfinite(near[2])


def test_accumulation_matches_flow_map_and_error_bound():
    """Increments given exactly on the grid: only the interpolation error remains.

    The truth iterates the map X ← X + w(X). Each step's bilinear error is at most
    h²/8 · max|∂²w| (h = 3 px), so after N steps the error is at most N times that.
    """
    h = 3.0
    xs = np.arange(0, L + 1, h)
    ys = np.arange(0, L + 1, h)
    X, Y = np.meshgrid(xs, ys)
    w_u, w_v = flow(X, Y)
    acc = LagrangianAccumulator(xs, ys)
    px, py = X.copy(), Y.copy()
    curvature = max(0.15, 0.1) * (2 * np.pi / L) ** 2
    errors = []
    for n in range(1, 41):
        acc.add(w_u, w_v)
        du, dv = flow(px, py)
        px, py = px + du, py + dv
        ok = np.isfinite(acc.u)
        err = np.max(np.hypot(acc.u - (px - X), acc.v - (py - Y))[ok])
        errors.append(err)
        assert err <= n * h * h / 8 * curvature * np.sqrt(2) + 1e-12
    # interior points are all tracked; points carried past the last node become NaN
    assert np.isfinite(acc.u[5:-10, 5:-10]).all()
    assert np.isnan(acc.u[:, -1]).all()
    print("\nmax interpolation error [px] after N = 1, 10, 20, 40 increments:",
          [f"{errors[n - 1]:.2e}" for n in (1, 10, 20, 40)])
    ds = acc.to_dataset()
    assert ds.u_total.attrs["units"] == "px" and ds.attrs["n_increments"] == 40


def _dic_sequence(motion, n_frames=7, shape=(120, 120)):
    """Correlate a rendered film frame to frame; RMS error of the total after each N."""
    pat = speckle_pattern(shape, seed=9)
    frames = [render_speckles(pat, shape, motion(k), bit_depth=8) for k in range(n_frames)]
    prev = None
    acc = None
    rms = []
    for k in range(1, n_frames):
        res = correlate(frames[k - 1], frames[k], subset_radius=15, step=5, initial_guess=prev)
        prev = res
        if acc is None:
            acc = LagrangianAccumulator(res.x.values, res.y.values)
        acc.add_result(res)
        X, Y = np.meshgrid(res.x.values, res.y.values)
        tu, tv = motion(k)(X, Y)
        e = np.hypot(acc.u - tu, acc.v - tv)
        rms.append(float(np.sqrt(np.nanmean(e**2))))
        assert np.isfinite(acc.u).mean() > 0.5
    return np.array(rms)


def test_dic_sequence_affine_motion_error_growth():
    """Known Lagrangian motion U(X, k) = k · (affine field) on 8-bit frames.

    First-order subsets capture affine increments exactly and bilinear interpolation
    of an affine increment is exact, so the total's error is the accumulated
    correlation error alone: at most linear in N (systematic part) and √N (noise).
    """

    def motion(k):
        return lambda x, y: (
            k * (0.3 + 0.002 * (x - 60) - 0.003 * (y - 60)),
            k * (-0.2 + 0.003 * (x - 60) + 0.001 * (y - 60)),
        )

    rms = _dic_sequence(motion)
    print("\naffine motion, RMS total error [px] after N = 1..6:", np.round(rms, 4))
    assert rms[0] < 0.005
    assert np.all(rms <= np.arange(1, 7) * rms[0] + 0.003)


def test_dic_sequence_sinusoid_bias_accumulates_linearly():
    """A sinusoidal increment is attenuated by the subset every frame, always the same
    way, so its error adds up linearly: after N frames it is N (1 − T) times the
    increment's amplitude, T the subset transfer (template mean of cos(k η))."""
    amp, wavelength = 0.1, 120.0
    kw = 2 * np.pi / wavelength

    def motion(k):
        return lambda x, y: (k * 0.3 + 0 * x, k * (-0.2 + amp * np.sin(kw * y)))

    rms = _dic_sequence(motion)
    off_x, off_y = subset_template(15)
    transfer = float(np.mean(np.cos(kw * off_y)))
    predicted = np.arange(1, 7) * (1 - transfer) * amp / np.sqrt(2)
    print("\nsinusoid, RMS total error [px] after N = 1..6:", np.round(rms, 4),
          "predicted from the transfer function:", np.round(predicted, 4))
    np.testing.assert_allclose(rms, predicted, rtol=0.3, atol=0.002)


def test_shape_mismatch():
    acc = LagrangianAccumulator(np.arange(4.0), np.arange(3.0))
    with pytest.raises(ValueError, match="grid shape"):
        acc.add(np.zeros((4, 3)), np.zeros((4, 3)))
