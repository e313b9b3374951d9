"""Green–Lagrange strains from displacement fields with known gradients."""

import numpy as np
import pytest
import xarray as xr

from trackers.strain import displacement_gradient, green_lagrange_strain


def field(u, v, xs, ys, units="px"):
    dims = ("y", "x")
    return xr.Dataset(
        {"u": (dims, u, {"units": units}), "v": (dims, v, {"units": units})},
        coords={"y": ("y", ys, {"units": units}), "x": ("x", xs, {"units": units})},
    )


@pytest.fixture
def affine():
    xs = np.arange(20, 200, 3.0)
    ys = np.arange(20, 140, 3.0)
    X, Y = np.meshgrid(xs, ys)
    F = np.array([[0.08, -0.05], [0.03, -0.12]])  # large, so the quadratic terms matter
    u = 1.5 + F[0, 0] * X + F[0, 1] * Y
    v = -0.7 + F[1, 0] * X + F[1, 1] * Y
    return field(u, v, xs, ys), F


def test_affine_field_gives_exact_green_lagrange(affine):
    ds, F = affine
    strain = green_lagrange_strain(ds, window_radius=2, frame_interval=1e-3, min_points=9)
    assert np.isfinite(strain.exx.values).all()  # corner windows keep 9 of 25 points
    # by default a window needs half its points: only the corners go missing
    default = green_lagrange_strain(ds, window_radius=2)
    assert np.isnan(default.exx.values).sum() == 4 * 3
    ux, uy, vx, vy = F.ravel()
    grad = np.array([[1 + ux, uy], [vx, 1 + vy]])
    E = 0.5 * (grad.T @ grad - np.eye(2))  # E = (FᵀF − I)/2, independent of eq:strain's form
    for name, value in (("exx", E[0, 0]), ("eyy", E[1, 1]), ("exy", E[0, 1])):
        np.testing.assert_allclose(strain[name].values, value, atol=1e-10)
    np.testing.assert_allclose(strain.epsilon_xx.values, ux, atol=1e-10)
    np.testing.assert_allclose(strain.gamma_xy.values, 0.5 * (uy + vx), atol=1e-10)
    np.testing.assert_allclose(strain.volumetric.values, ux + vy, atol=1e-10)
    np.testing.assert_allclose(strain.volumetric_rate.values, (ux + vy) / 1e-3, rtol=1e-9)
    np.testing.assert_allclose(strain.shear_rate.values, 0.5 * (uy + vx) / 1e-3, rtol=1e-9)
    assert strain.shear_rate.attrs["units"] == "s-1"
    assert all("units" in strain[v].attrs and "long_name" in strain[v].attrs for v in strain)


def test_nan_aware_fit_keeps_exactness_and_does_not_fill_holes(affine):
    ds, F = affine
    u = ds.u.values.copy()
    u[10:13, 20:25] = np.nan  # a hole (e.g. a channel)
    u[0, :] = np.nan
    ds = ds.assign(u=(("y", "x"), u, {"units": "px"}))
    strain = green_lagrange_strain(ds, window_radius=2)
    ok = np.isfinite(strain.exx.values)
    assert not ok[10:13, 20:25].any() and not ok[0].any()
    assert ok.sum() > 0.9 * ok.size
    np.testing.assert_allclose(strain.du_dx.values[ok], F[0, 0], atol=1e-10)


def test_quadratic_field_gradient_and_window():
    """For u = a x², the centred plane fit returns the exact derivative 2 a x."""
    xs = np.arange(0, 90, 3.0)
    ys = np.arange(0, 60, 3.0)
    X, Y = np.meshgrid(xs, ys)
    ux, uy, vx, vy = displacement_gradient(1e-3 * X**2, 0 * X, 3.0, 3.0, window_radius=3)
    inner = (slice(3, -3), slice(3, -3))
    np.testing.assert_allclose(ux[inner], 2e-3 * X[inner], atol=1e-12)
    np.testing.assert_allclose(uy[inner], 0, atol=1e-12)


def test_mixed_units_need_pixel_size(affine):
    ds, F = affine
    ds_m = ds.assign_coords(
        x=("x", ds.x.values * 7e-4, {"units": "m"}), y=("y", ds.y.values * 7e-4, {"units": "m"})
    )
    with pytest.raises(ValueError, match="pixel_size"):
        green_lagrange_strain(ds_m)
    s = green_lagrange_strain(ds_m, pixel_size=7e-4, min_points=9)
    np.testing.assert_allclose(s.du_dx.values, F[0, 0], atol=1e-10)


def test_bad_input(affine):
    ds, _ = affine
    with pytest.raises(KeyError, match="u_total"):
        green_lagrange_strain(ds, u="u_total")
    with pytest.raises(ValueError, match="window_radius"):
        green_lagrange_strain(ds, window_radius=0)
    with pytest.raises(ValueError, match="frame_interval"):
        green_lagrange_strain(ds, frame_interval=-1.0)
    with pytest.raises(TypeError, match="Dataset"):
        green_lagrange_strain(ds.u)
