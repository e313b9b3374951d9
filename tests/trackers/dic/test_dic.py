"""Accuracy and robustness of the subset DIC engine against rendered speckles."""

import numpy as np
import pytest
from scipy import ndimage

from pde_granular.virtual import render_speckles, speckle_pattern
from trackers.dic import SplineImage, correlate, subset_template
from trackers.dic.bspline import evaluate, spline_coefficients

SHAPE = (120, 120)


@pytest.fixture(scope="module")
def pattern():
    return speckle_pattern(SHAPE, seed=4)


@pytest.fixture(scope="module")
def reference(pattern):
    return render_speckles(pattern, SHAPE)


# --- speckle renderer (the ground truth of every test here) -------------------------


def test_renderer_integrates_spots_exactly():
    from pde_granular.virtual import SpecklePattern

    pat = SpecklePattern(np.array([20.3]), np.array([15.7]), np.array([1.5]), np.array([0.8]))
    img = render_speckles(pat, (32, 40), background=0.0)
    # total flux of a Gaussian spot A exp(-r²/2σ²) is 2π σ² A
    assert img.sum() == pytest.approx(2 * np.pi * 1.5**2 * 0.8, rel=1e-6)
    yy, xx = np.mgrid[0:32, 0:40]
    assert (img * xx).sum() / img.sum() == pytest.approx(20.3, abs=1e-6)
    assert (img * yy).sum() / img.sum() == pytest.approx(15.7, abs=1e-6)
    # pixel integration adds 1/12 px² to the variance of the spot
    var_x = (img * (xx - 20.3) ** 2).sum() / img.sum()
    assert var_x == pytest.approx(1.5**2 + 1 / 12, rel=1e-5)
    moved = render_speckles(pat, (32, 40), lambda x, y: (0.1 * x, 0 * y), background=0.0,
                            deform_spots=True)
    var_moved = (moved * (xx - 20.3 * 1.1) ** 2).sum() / moved.sum()
    assert var_moved == pytest.approx((1.5 * 1.1) ** 2 + 1 / 12, rel=1e-5)
    eight = render_speckles(pat, (32, 40), bit_depth=8, noise=0.01, seed=0)
    assert eight.dtype == np.uint8 and eight.max() <= 255
    with pytest.raises(ValueError, match="deform_spots"):
        render_speckles(pat, (32, 40), (0.1, 0.0), deform_spots=True)


# --- interpolation --------------------------------------------------------------------


@pytest.mark.parametrize("order", [3, 5])
def test_spline_matches_scipy_and_interpolates_pixels(order):
    rng = np.random.default_rng(0)
    img = rng.random((30, 40))
    coef = spline_coefficients(img, order)
    x = rng.uniform(3, 36, 200)
    y = rng.uniform(3, 26, 200)
    ours = evaluate(coef, x, y, order)
    theirs = ndimage.map_coordinates(img, [y, x], order=order, mode="reflect")
    np.testing.assert_allclose(ours, theirs, atol=1e-9)
    # the interpolant passes through every pixel value, borders included
    yy, xx = np.mgrid[0:30, 0:40]
    np.testing.assert_allclose(evaluate(coef, xx, yy, order), img, atol=1e-9)


@pytest.mark.parametrize("interp", ["bicubic", "quintic"])
def test_spline_gradient_is_derivative_of_interpolant(interp):
    rng = np.random.default_rng(1)
    img = ndimage.gaussian_filter(rng.random((40, 40)), 1.0)
    s = SplineImage(img, interp)
    gx, gy = s.gradient
    h = 1e-5
    yy, xx = np.mgrid[5:35, 5:35].astype(float)
    fd_x = (s(xx + h, yy) - s(xx - h, yy)) / (2 * h)
    fd_y = (s(xx, yy + h) - s(xx, yy - h)) / (2 * h)
    np.testing.assert_allclose(gx[5:35, 5:35], fd_x, atol=1e-7)
    np.testing.assert_allclose(gy[5:35, 5:35], fd_y, atol=1e-7)


# --- accuracy -----------------------------------------------------------------------------


def test_subpixel_translations_noise_free(pattern, reference):
    """Bias ≤ 0.002 px and RMS ≤ 0.003 px for shifts 0 … 1 px in 0.1 px steps."""
    for shift in np.arange(0.0, 1.01, 0.1):
        moved = render_speckles(pattern, SHAPE, displacement=(shift, -0.5 * shift))
        res = correlate(reference, moved, subset_radius=20, step=6)
        assert int(res.converged.sum()) >= 0.9 * res.u.size
        err_u = res.u.values - shift
        err_v = res.v.values + 0.5 * shift
        for err in (err_u, err_v):
            assert abs(np.nanmean(err)) <= 0.002, shift
            assert np.sqrt(np.nanmean(err**2)) <= 0.003, shift
        assert np.nanmin(res.correlation) > 0.999


def test_translations_8bit_with_noise(pattern):
    for shift in (0.0, 0.3, 0.5, 0.8):
        ref8 = render_speckles(pattern, SHAPE, bit_depth=8, noise=0.01, seed=10)
        def8 = render_speckles(
            pattern, SHAPE, displacement=(shift, 0.5 * shift), bit_depth=8, noise=0.01, seed=11
        )
        assert ref8.dtype == np.uint8
        res = correlate(ref8, def8, subset_radius=20, step=6)
        rms = np.sqrt(np.nanmean((res.u.values - shift) ** 2))
        assert rms <= 0.01
        assert np.sqrt(np.nanmean((res.v.values - 0.5 * shift) ** 2)) <= 0.01


def test_homogeneous_strain(pattern, reference):
    c = SHAPE[1] / 2
    moved = render_speckles(
        pattern, SHAPE, displacement=lambda x, y: (0.01 * (x - c), -0.005 * (y - c))
    )
    res = correlate(reference, moved, subset_radius=20, step=6)
    assert abs(float(res.du_dx.mean()) - 0.01) <= 1e-4
    assert abs(float(res.dv_dy.mean()) + 0.005) <= 1e-4
    assert abs(float(res.du_dy.mean())) <= 1e-4
    assert abs(float(res.dv_dx.mean())) <= 1e-4
    x = res.x.values[None, :]
    assert np.sqrt(np.nanmean((res.u.values - 0.01 * (x - c)) ** 2)) <= 0.003


@pytest.mark.parametrize("radius,shape", [(10, "square"), (10, "circle"), (20, "circle")])
def test_sinusoid_attenuation_of_first_order_subsets(radius, shape):
    """A first-order subset returns the subset mean of a sinusoidal displacement.

    For ``u = A sin(k x)`` the affine least-squares fit over a symmetric subset has the
    subset average as its constant term, so the measured amplitude is ``A`` times the
    template mean of ``cos(k ξ)`` (a discrete sinc for a square, ≈ 2 J1(kR)/(kR) for a
    circle), assuming the speckle gradients weight the subset uniformly.
    """
    shape_img = (80, 200)
    pat = speckle_pattern(shape_img, seed=5)
    ref = render_speckles(pat, shape_img)
    amp, wavelength = 0.5, 60.0
    k = 2 * np.pi / wavelength
    moved = render_speckles(pat, shape_img, displacement=lambda x, y: (amp * np.sin(k * x), 0 * x))
    res = correlate(ref, moved, subset_radius=radius, step=2, shape=shape)
    off_x, _ = subset_template(radius, shape)
    expected = float(np.mean(np.cos(k * off_x)))
    x = np.broadcast_to(res.x.values[None, :], res.u.shape)
    u = res.u.values
    ok = np.isfinite(u)
    design = np.c_[np.sin(k * x[ok]), np.cos(k * x[ok])]
    coef, *_ = np.linalg.lstsq(design, u[ok], rcond=None)
    ratio = float(np.hypot(*coef)) / amp
    assert ratio == pytest.approx(expected, abs=0.03)
    assert ratio < 0.95  # the attenuation is real, not a perfect recovery


def test_intensity_changes_do_not_bias_znssd(pattern, reference):
    moved = render_speckles(pattern, SHAPE, displacement=(0.25, 0.0))
    res = correlate(reference, 1.7 * moved + 0.3, subset_radius=20, step=10)
    assert np.nanmax(np.abs(res.u.values - 0.25)) < 0.003
    assert np.nanmin(res.correlation) > 0.999
    assert np.nanmax(res.correlation) <= 1.0 + 1e-12


def test_large_translation_found_from_fft_seed(pattern, reference):
    moved = render_speckles(pattern, SHAPE, displacement=(7.3, -4.6))
    res = correlate(reference, moved, subset_radius=15, step=8)
    ok = res.converged.values == 1
    assert ok.sum() > 0.6 * ok.size
    np.testing.assert_allclose(res.u.values[ok], 7.3, atol=0.005)
    np.testing.assert_allclose(res.v.values[ok], -4.6, atol=0.005)


def test_warm_start_matches_cold_start(pattern, reference):
    moved = render_speckles(pattern, SHAPE, displacement=(0.4, 0.1))
    cold = correlate(reference, moved, subset_radius=15, step=8)
    warm = correlate(reference, moved, subset_radius=15, step=8, initial_guess=cold)
    np.testing.assert_allclose(warm.u.values, cold.u.values, atol=2e-4, equal_nan=True)
    assert float(warm.iterations.where(warm.converged == 1).mean()) <= float(
        cold.iterations.where(cold.converged == 1).mean()
    )
    uniform = correlate(reference, moved, subset_radius=15, step=8, initial_guess=(0.4, 0.1))
    np.testing.assert_allclose(uniform.u.values, cold.u.values, atol=2e-4, equal_nan=True)


def test_serial_equals_parallel(pattern, reference):
    moved = render_speckles(pattern, SHAPE, displacement=(0.6, 0.2))
    a = correlate(reference, moved, subset_radius=15, step=8, parallel=False)
    b = correlate(reference, moved, subset_radius=15, step=8, parallel=True)
    np.testing.assert_allclose(a.u.values, b.u.values, atol=1e-4, equal_nan=True)


def test_quintic_and_zero_order(pattern, reference):
    moved = render_speckles(pattern, SHAPE, displacement=(0.35, 0.0))
    q = correlate(reference, moved, subset_radius=15, step=10, interpolation="quintic")
    assert abs(np.nanmean(q.u.values) - 0.35) < 0.002
    z = correlate(reference, moved, subset_radius=15, step=10, shape_order=0)
    assert "du_dx" not in z
    assert abs(np.nanmean(z.u.values) - 0.35) < 0.002


# --- regions of interest and flags ---------------------------------------------------------


def test_roi_outside_points_are_nan_and_flagged(pattern, reference):
    moved = render_speckles(pattern, SHAPE, displacement=(0.2, 0.2))
    roi = np.ones(SHAPE, dtype=bool)
    roi[:, 50:70] = False  # a channel splits the packing into two regions
    res = correlate(reference, moved, subset_radius=12, step=6, roi=roi)
    inside = roi[np.ix_(res.y.values, res.x.values)]
    assert np.all(np.isnan(res.u.values[~inside]))
    assert np.all(res.flag.values[~inside] == 1)
    # both sides of the channel get correlated (a new seed goes into the far region)
    left = res.u.values[:, res.x.values < 50]
    right = res.u.values[:, res.x.values >= 70]
    assert np.isfinite(left).mean() > 0.8 and np.isfinite(right).mean() > 0.8
    np.testing.assert_allclose(res.u.values[inside & np.isfinite(res.u.values)], 0.2, atol=0.01)
    assert res.flag.attrs["flag_meanings"].split()[1] == "outside_roi"
    for name in ("u", "v", "correlation", "converged", "flag", "du_dx"):
        assert "units" in res[name].attrs and "long_name" in res[name].attrs


def test_textureless_image_is_flagged_not_invented():
    flat = np.full((80, 80), 100.0)
    with pytest.warns(RuntimeWarning, match="no texture"):
        res = correlate(flat, flat.copy(), subset_radius=10, step=10)
    assert np.all(np.isnan(res.u.values))
    assert np.all(res.flag.values == 3)
    assert int(res.converged.sum()) == 0


def test_partly_textureless_image(pattern, reference):
    img = reference.copy()
    img[:, :60] = 0.1  # left half has no speckles
    res = correlate(img, img.copy(), subset_radius=10, step=10)
    left = res.x.values + 10 < 60
    assert np.all(np.isnan(res.u.values[:, left]))
    assert np.all(np.isin(res.flag.values[:, left], [3, 8]))
    right = res.x.values - 10 > 60
    assert np.isfinite(res.u.values[:, right]).all()


def test_seeding_stops_after_failed_seeds(pattern, reference, monkeypatch):
    # the right half of the deformed image is unrelated noise: every seed placed
    # there fails, the left half (shifted speckles) is found all the same
    import trackers.dic.engine as engine

    rng = np.random.default_rng(7)
    moved = render_speckles(pattern, SHAPE, displacement=(0.3, 0.0))
    moved[:, 60:] = rng.uniform(0.2, 0.8, (SHAPE[0], SHAPE[1] - 60))
    placed = []
    original = engine.integer_displacement

    def counting(*args):
        placed.append(args[2:4])
        return original(*args)

    monkeypatch.setattr(engine, "integer_displacement", counting)
    counts, results = {}, {}
    for limit in (1, 32):
        placed.clear()
        results[limit] = correlate(reference, moved, subset_radius=10, step=5, n_seeds=1,
                                   seeds=[(20, 50)], max_failed_seeds=limit)
        counts[limit] = len(placed)
    # one seed on the left, then one failed seed on the right ends the search
    assert counts[1] == 2
    assert counts[32] > counts[1]
    for res in results.values():
        left = res.x.values + 10 < 60
        np.testing.assert_allclose(res.u.values[:, left], 0.3, atol=0.01)
        right = res.x.values - 10 > 60
        assert np.all(np.isnan(res.u.values[:, right]))
    assert np.array_equal(np.isfinite(results[1].u.values), np.isfinite(results[32].u.values))


@pytest.mark.parametrize(
    "kwargs,exc,match",
    [
        ({"deformed": np.zeros((100, 120))}, ValueError, "same shape"),
        ({"deformed": np.zeros(SHAPE, dtype=np.float32)}, TypeError, "same dtype"),
        ({"subset_radius": 70}, ValueError, "subset_radius"),
        ({"subset_radius": 2.5}, ValueError, "subset_radius"),
        ({"step": 0}, ValueError, "step"),
        ({"shape": "hexagon"}, ValueError, "shape"),
        ({"shape_order": 3}, ValueError, "shape_order"),
        ({"interpolation": "linear"}, ValueError, "interpolation"),
        ({"roi": np.ones(SHAPE)}, TypeError, "roi"),
        ({"roi": np.ones((5, 5), dtype=bool)}, ValueError, "roi"),
    ],
)
def test_bad_input_raises(reference, kwargs, exc, match):
    args = {"reference": reference, "deformed": reference.copy()}
    args.update(kwargs)
    with pytest.raises(exc, match=match):
        correlate(**args)


def test_nan_pixels_raise(reference):
    bad = reference.copy()
    bad[10, 10] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        correlate(reference, bad)
    with pytest.raises(ValueError, match="2-D"):
        correlate(reference[0], reference[0])


def test_explicit_seeds(pattern, reference):
    moved = render_speckles(pattern, SHAPE, displacement=(3.2, 0.0))
    res = correlate(reference, moved, subset_radius=15, step=8, seeds=[(60, 60)], n_seeds=1)
    ok = res.converged.values == 1
    assert ok.mean() > 0.6
    np.testing.assert_allclose(res.u.values[ok], 3.2, atol=0.005)
    with pytest.raises(ValueError, match="outside the subset grid"):
        correlate(reference, moved, subset_radius=15, step=8, seeds=[(500, 60)])
    with pytest.raises(ValueError, match=r"seeds\[0\]"):
        correlate(reference, moved, subset_radius=15, step=8, seeds=[(1, 2, 3)])


def test_displacement_beyond_search_is_not_invented(pattern, reference):
    """A shift larger than the FFT search window cannot be found: NaN, never a guess."""
    moved = render_speckles(pattern, SHAPE, displacement=(14.0, 0.0))
    res = correlate(reference, moved, subset_radius=15, step=10, search_radius=5)
    ok = res.converged.values == 1
    if ok.any():  # anything reported must be right
        np.testing.assert_allclose(res.u.values[ok], 14.0, atol=0.01)
    assert np.all(np.isnan(res.u.values[~ok]))


# --- second-order (quadratic) shape functions ------------------------------------------


def test_second_order_translation_and_curvature(pattern, reference):
    for shift in (0.0, 0.4, 1.0):
        moved = render_speckles(pattern, SHAPE, displacement=(shift, -0.5 * shift))
        res = correlate(reference, moved, subset_radius=20, step=6, shape_order=2)
        err = res.u.values - shift
        assert abs(np.nanmean(err)) <= 0.002 and np.sqrt(np.nanmean(err**2)) <= 0.003
        assert np.nanmax(np.abs(res.d2u_dx2.values)) < 1e-3
    c = SHAPE[1] / 2

    def quad(x, y):
        return 0.01 * (x - c) + 2e-4 * (x - c) ** 2, -0.005 * (y - c)

    moved = render_speckles(pattern, SHAPE, displacement=quad)
    second = correlate(reference, moved, subset_radius=20, step=6, shape_order=2)
    first = correlate(reference, moved, subset_radius=20, step=6, shape_order=1)
    x = second.x.values[None, :].astype(float)
    truth = 0.01 * (x - c) + 2e-4 * (x - c) ** 2
    rms2 = np.sqrt(np.nanmean((second.u.values - truth) ** 2))
    rms1 = np.sqrt(np.nanmean((first.u.values - truth) ** 2))
    # a first-order subset reads the subset mean of the curvature term, 2e-4 <ξ²> ≈
    # 2e-4 R²/4 = 0.02 px; the quadratic subset follows it
    assert rms1 > 0.015 and rms2 < 0.006
    assert float(second.d2u_dx2.mean()) == pytest.approx(4e-4, abs=2e-5)
    assert second.d2u_dx2.attrs["units"] == "px-1"


@pytest.mark.parametrize("radius", [10, 20])
def test_second_order_sinusoid_resolution(radius):
    """Quadratic subsets attenuate a sinusoid far less than affine ones.

    Uniform-weight prediction: the constant term of the least-squares fit of
    ``cos(k ξ)`` by ``1, ξ, η, ξ², ξη, η²`` over the template. With the renderer's
    rigid spots (they move but do not stretch) the measured ratio sits about 4 %
    below it (0.96 against 0.997 at R = 10, 0.92 against 0.958 at R = 20); with
    ``deform_spots=True`` about 2 % above. On the DIC Challenge images, which carry
    the real deformation, it agrees to within the noise
    (``test_dic_challenge.py``), so the offset belongs to the synthetic images. The
    test allows 0.06.
    """
    shape_img = (80, 200)
    pat = speckle_pattern(shape_img, seed=5)
    ref = render_speckles(pat, shape_img)
    amp, k = 0.5, 2 * np.pi / 60.0
    moved = render_speckles(pat, shape_img, displacement=lambda x, y: (amp * np.sin(k * x), 0 * x))
    res = correlate(ref, moved, subset_radius=radius, step=2, shape_order=2)
    ox, oy = subset_template(radius)
    basis = np.c_[np.ones(ox.size), ox, oy, ox**2, ox * oy, oy**2]
    predicted = float(np.linalg.lstsq(basis, np.cos(k * ox), rcond=None)[0][0])
    first_order = float(np.mean(np.cos(k * ox)))
    x = np.broadcast_to(res.x.values[None, :], res.u.shape)
    u = res.u.values
    ok = np.isfinite(u)
    assert ok.mean() > 0.9
    coef, *_ = np.linalg.lstsq(np.c_[np.sin(k * x[ok]), np.cos(k * x[ok])], u[ok], rcond=None)
    ratio = float(np.hypot(*coef)) / amp
    assert ratio == pytest.approx(predicted, abs=0.06)
    assert ratio > first_order + 0.05


def test_empty_roi_says_so(reference):
    with pytest.warns(RuntimeWarning, match="ROI is empty"):
        res = correlate(reference, reference.copy(), subset_radius=10, step=10,
                        roi=np.zeros(SHAPE, dtype=bool))
    assert np.all(res.flag.values == 1) and np.all(np.isnan(res.u.values))
