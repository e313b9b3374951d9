"""Direction correlation, grid-to-DIC interpolation, Bingham fits and velocity profiles."""

import numpy as np
import pytest
import xarray as xr

from trackers.coupling import (
    bingham_fit,
    direction_correlation,
    direction_correlation_by_growth,
    front_region,
    growth_intervals,
    interpolate_to_points,
    mean_direction_correlation,
    rheology_dataset,
    rheology_from_datasets,
    speed_noise_floor,
    transverse_velocity_profile,
    velocity_profile_ahead,
    velocity_window_frames,
    windowed_velocity,
)


def test_direction_correlation_along_against_across():
    rng = np.random.default_rng(0)
    gx, gy = rng.normal(size=(2, 50)) * 1e5
    k = 1e-9  # m per Pa/m
    np.testing.assert_allclose(direction_correlation(gx, gy, -k * gx, -k * gy, 1e-6), 1.0)
    np.testing.assert_allclose(direction_correlation(gx, gy, k * gx, k * gy, 1e-6), -1.0)
    np.testing.assert_allclose(direction_correlation(gx, gy, -k * gy, k * gx, 1e-6), 0.0, atol=1e-12)
    # 45 degrees
    c = direction_correlation(1.0, 0.0, -1e-3, 1e-3, 1e-6)
    assert c == pytest.approx(np.sqrt(0.5))
    # below threshold -> excluded
    assert np.isnan(direction_correlation(1.0, 0.0, -50e-6, 0.0))
    assert direction_correlation(1.0, 0.0, -80e-6, 0.0) == pytest.approx(1.0)
    mean, n = mean_direction_correlation([1.0, np.nan, 0.0])
    assert mean == pytest.approx(0.5) and n == 2


def test_interpolation_of_linear_field_is_exact_and_nan_outside():
    gx = (np.arange(20) + 0.5) * 2e-3
    gy = (np.arange(10) + 0.5) * 2e-3
    field = 3.0 + 2e3 * gx[:, None] - 5e2 * gy[None, :]
    x = np.array([0.0, 0.0005, 0.013, 0.0399, 0.041])  # faces and beyond
    y = np.array([0.0, 0.0071, 0.02])
    out = interpolate_to_points(field, gx, gy, x, y)
    assert out.shape == (3, 5)
    expected = 3.0 + 2e3 * x[None, :] - 5e2 * y[:, None]
    np.testing.assert_allclose(out[:, :4], expected[:, :4], rtol=1e-12)
    assert np.isnan(out[:, 4]).all()
    with pytest.raises(ValueError, match="grid shape"):
        interpolate_to_points(field.T, gx, gy, x, y)


ALPHA = 1e-6  # m^2/(Pa s) = 10 cm^2/(kPa s)
GRAD_C = 1e5  # Pa/m = 10 kPa/cm


def synthetic_fit(seed, n=150, noise=0.02):
    rng = np.random.default_rng(seed)
    g = rng.uniform(1.2 * GRAD_C, 5 * GRAD_C, n)
    v = ALPHA * (g - GRAD_C) + rng.normal(0, noise, n)
    return bingham_fit(g, v, gap=1e-3)


def test_bingham_fit_exact_data():
    g = np.linspace(2e5, 6e5, 20)
    fit = bingham_fit(g, ALPHA * (g - GRAD_C), gap=1e-3)
    assert fit.alpha == pytest.approx(ALPHA, rel=1e-10)
    assert fit.threshold_gradient == pytest.approx(GRAD_C, rel=1e-8)
    assert fit.viscosity == pytest.approx(1e-6 / ALPHA, rel=1e-10)  # 1 Pa s
    assert fit.intercept == pytest.approx(-ALPHA * GRAD_C, rel=1e-8)
    assert fit.alpha_error < 1e-12 and fit.n_points == 20


def test_bingham_fit_uncertainty_coverage_over_seeds():
    fits = [synthetic_fit(seed) for seed in range(300)]
    for value, name in ((ALPHA, "alpha"), (GRAD_C, "threshold_gradient"),
                        (1e-6 / ALPHA, "viscosity")):
        est = np.array([getattr(f, name) for f in fits])
        err = np.array([getattr(f, name + "_error") for f in fits])
        z = np.abs(est - value) / err
        # Gaussian errors: 68.3 % within 1 sigma, 95.4 % within 2 sigma
        assert 0.60 < np.mean(z < 1) < 0.76, (name, np.mean(z < 1))
        assert np.mean(z < 2) > 0.91, (name, np.mean(z < 2))
        # the reported error is the actual scatter of the estimates
        assert np.std(est) == pytest.approx(np.median(err), rel=0.2)
    noise = np.array([f.residual_std for f in fits])
    assert np.mean(noise) == pytest.approx(0.02, rel=0.05)


def test_bingham_fit_degenerate_and_bad_input():
    assert np.isnan(bingham_fit([1.0, 2.0], [1.0, 2.0]).alpha)
    assert np.isnan(bingham_fit([1.0, 1.0, 1.0], [1.0, 2.0, 3.0]).alpha)
    fit = bingham_fit([1.0, 2.0, np.nan, 3.0, 4.0], [1.0, 2.0, 5.0, np.nan, 4.0])
    assert fit.n_points == 3 and fit.alpha == pytest.approx(1.0)
    with pytest.raises(ValueError, match="same size"):
        bingham_fit([1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match="gap"):
        bingham_fit([1.0, 2.0, 3.0], [1.0, 2.0, 3.0], gap=0)


def test_velocity_profiles_ahead_of_the_tip():
    x = (np.arange(100) + 0.5) * 2e-3
    y = (np.arange(40) + 0.5) * 2e-3  # width 8 cm
    tip = 0.05
    d = x - tip
    central = np.abs(y - 0.04) <= 0.02
    vx = np.where(central[:, None], 0.3 - 1.0 * d[None, :], 99.0)  # outside: must be ignored
    dist, prof = velocity_profile_ahead(vx, x, y, tip)
    np.testing.assert_allclose(dist, d[x > tip])
    np.testing.assert_allclose(prof, 0.3 - dist, rtol=1e-12)
    region = front_region(x, y, tip)
    assert region.sum() == central.sum() * (x > tip).sum()
    # v_y: odd in y - centre inside the band, garbage elsewhere
    band = np.abs(x - (tip + 0.015)) <= 0.0125
    vy = np.where(band[None, :], 0.1 * (y[:, None] - 0.04), -5.0)
    off, prof_y = transverse_velocity_profile(vy, x, y, tip)
    np.testing.assert_allclose(off, y - 0.04)
    np.testing.assert_allclose(prof_y, 0.1 * off, atol=1e-15)


def make_pair(times_dic=None, dic_in_px=False, noise=0.0, grad_c=1e4):
    """Pressure P = p_in (1 - x/L)^2 (|grad P| varies along x) and a DIC run that
    moves along -grad P with |v| = alpha (|grad P| - grad_c) ahead of the tip."""
    L, W, h = 0.2, 0.08, 2e-3
    p_in = 1e5
    gx = (np.arange(int(L / h)) + 0.5) * h
    gy = (np.arange(int(W / h)) + 0.5) * h
    times = np.array([1e-3, 2e-3, 3e-3])
    p = p_in * (1 - gx[None, :, None] / L) ** 2 * np.ones((times.size, gx.size, gy.size))
    mask = np.zeros(p.shape, np.int8)
    tips = [0.02, 0.04, 0.06]
    for k, tip in enumerate(tips):
        # the channel's cells are excluded from the gradient (NaN), so their stored
        # values do not matter; keeping the analytic field there keeps the test exact
        mask[k, gx < tip, 15:25] = 1
    pds = xr.Dataset(
        {"pressure": (("time", "x", "y"), p), "channel_mask": (("time", "x", "y"), mask)},
        coords={"time": times, "x": gx, "y": gy},
        attrs={"p_in": p_in, "length": L, "width": W, "gap": 1e-3},
    )
    dx = 3 * 0.7e-3
    x = np.arange(10e-3, L - 10e-3, dx)
    y = np.arange(10e-3, W - 10e-3, dx)
    grad = 2 * p_in * (1 - x / L) / L  # |dP/dx|, positive
    alpha = 1e-6
    speed = np.clip(alpha * (grad - grad_c), 0, None) * np.ones((y.size, 1))
    vx = np.broadcast_to(speed, (times.size, y.size, x.size)).copy()
    rng = np.random.default_rng(1)
    vx += noise * rng.normal(size=vx.shape)
    dt = 1e-3
    dds = xr.Dataset(
        {"u": (("time", "y", "x"), vx * dt), "v": (("time", "y", "x"), 0 * vx),
         "vx": (("time", "y", "x"), vx), "vy": (("time", "y", "x"), 0 * vx)},
        coords={"time": times if times_dic is None else times_dic,
                "y": y / (0.7e-3 if dic_in_px else 1), "x": x / (0.7e-3 if dic_in_px else 1)},
    )
    return pds, dds, alpha, grad_c, tips


def test_rheology_from_datasets_recovers_synthetic_rheology():
    pds, dds, alpha, grad_c, tips = make_pair()
    out = rheology_from_datasets(pds, dds, compaction_time=2e-3)
    np.testing.assert_allclose(out["tip_x"], [t - 1e-3 for t in tips])  # last masked centre
    # ahead of the tip the gradient (interior, quadratic P) is exact at the DIC points
    np.testing.assert_allclose(out["alpha"], alpha, rtol=1e-6)
    np.testing.assert_allclose(out["threshold_gradient"], grad_c, rtol=1e-6)
    np.testing.assert_allclose(out["bingham_viscosity"], 1e-6 / alpha, rtol=1e-6)
    np.testing.assert_allclose(out["direction_correlation_mean"], 1.0)
    np.testing.assert_allclose(out["t_over_tc"], [0.5, 1.0, 1.5])
    for name in out.data_vars:
        assert "units" in out[name].attrs


def test_rheology_mismatch_errors():
    pds, dds, *_ = make_pair(times_dic=np.array([1e-3, 2.5e-3, 3e-3]))
    with pytest.raises(ValueError, match="mismatched times"):
        rheology_from_datasets(pds, dds)
    pds, dds, *_ = make_pair(dic_in_px=True)
    with pytest.raises(ValueError, match="mismatched grids"):
        rheology_from_datasets(pds, dds)
    pds, dds, *_ = make_pair()
    with pytest.raises(KeyError, match="vx"):
        rheology_from_datasets(pds, dds.drop_vars("vx"))


def test_velocity_window_averages_frames_before_the_fit():
    pds, dds, alpha, grad_c, _ = make_pair()
    # alternate +-20 % between frames: a 2-frame window (k, k+1) cancels it exactly
    sign = xr.DataArray([1.2, 0.8, 1.2], dims="time")
    dds = dds.assign(vx=dds["vx"] * sign)
    raw = rheology_from_datasets(pds, dds, window=1)
    np.testing.assert_allclose(raw["alpha"], alpha * np.array([1.2, 0.8, 1.2]), rtol=1e-6)
    avg = rheology_from_datasets(pds, dds, window=2)
    np.testing.assert_allclose(avg["alpha"][:-1], alpha, rtol=1e-6)
    np.testing.assert_allclose(avg["alpha"][-1], 1.2 * alpha, rtol=1e-6)  # shortened window
    assert avg.attrs["velocity_window_frames"] == 2
    # the default is the paper's 10 ms: all three 1 ms frames here
    paper = rheology_from_datasets(pds, dds)
    assert paper.attrs["velocity_window_frames"] == 10
    assert paper.attrs["velocity_window_s"] == pytest.approx(10e-3)
    with pytest.raises(ValueError, match="window"):
        rheology_from_datasets(pds, dds, window=0)


def test_windowed_velocity_is_centred_on_the_frame_time():
    # v(t) = a t: frame j stores the mean over (t_j - dt, t_j], a (t_j - dt/2); the
    # 10 ms window of frame k spans [t_k - 5 dt, t_k + 5 dt], whose mean is a t_k
    dt, a = 1e-3, 50.0
    t = np.arange(1, 41) * dt
    v = (a * (t - dt / 2))[:, None, None] * np.ones((1, 2, 3))
    ds = xr.Dataset({"vx": (("time", "y", "x"), v), "vy": (("time", "y", "x"), 0 * v)},
                    coords={"time": t}, attrs={"frame_interval_s": dt})
    out = windowed_velocity(ds)
    assert out.attrs["velocity_window_frames"] == 10
    inner = slice(4, -5)  # full windows only
    np.testing.assert_allclose(out["vx"].values[inner, 0, 0], a * t[inner], rtol=1e-12)
    # a shortened window at the start: frames 1..6 -> mean of a (t - dt/2) over them
    np.testing.assert_allclose(out["vx"].values[0, 0, 0], a * (3.5 * dt - dt / 2))
    # a point inside the channel (NaN) for some frames averages its finite values only
    v2 = v.copy()
    v2[:20, 0, 0] = np.nan
    got = windowed_velocity(ds.assign(vx=(("time", "y", "x"), v2)))["vx"].values[:, 0, 0]
    assert np.isnan(got[:15]).all() and np.isfinite(got[15:]).all()
    # averaging twice is refused unless it is the same window; gaps are refused
    assert windowed_velocity(out) is out
    with pytest.raises(ValueError, match="already averaged"):
        windowed_velocity(out, 2)
    with pytest.raises(ValueError, match="not consecutive"):
        windowed_velocity(ds.isel(time=slice(0, None, 3)))
    assert velocity_window_frames(ds.assign_attrs(frame_interval_s=2e-3)) == 5


def test_direction_correlation_by_growth_intervals():
    # final length 0.4 m, step 2.5 % = 1 cm: a channel growing 5 mm per frame makes
    # intervals of two frames each
    n = 80
    t = np.arange(1, n + 1) * 1e-3
    length = 0.005 * np.arange(1, n + 1)
    idx = growth_intervals(length)
    assert idx[-1] == 39 and np.all(np.diff(idx) >= 0)
    assert np.all(np.bincount(idx)[1:-1] == 2)
    # C_dir = +1 in even frames with 3 points, 0 in odd frames with 1 point
    c = np.where(np.arange(n) % 2 == 0, 1.0, 0.0)
    count = np.where(np.arange(n) % 2 == 0, 3, 1)
    out = direction_correlation_by_growth(t, c, count, length)
    inner = out.sel(growth_interval=slice(1, 38))
    np.testing.assert_allclose(inner["direction_correlation_interval_mean"], 0.75)
    np.testing.assert_array_equal(inner["direction_correlation_interval_points"], 4)
    for name in out.data_vars:
        assert "units" in out[name].attrs
    # no channel at all: one interval over the whole run
    flat = direction_correlation_by_growth(t, c, count, np.zeros(n))
    assert flat.sizes["growth_interval"] == 1
    assert flat["interval_start"].item() == t[0] and flat["interval_end"].item() == t[-1]


def _with_totals(dds, dt=1e-3):
    """Add the total displacements a DIC run would have accumulated [m]."""
    return dds.assign(u_total=(dds["vx"] * dt).cumsum("time"), v_total=(dds["vy"] * dt).cumsum("time"))


def test_speed_noise_floor_from_resting_points():
    rng = np.random.default_rng(3)
    shape = (4, 60, 80)
    sigma = 0.01
    vx = sigma * rng.normal(size=shape)
    vy = sigma * rng.normal(size=shape)
    moving = np.zeros(shape, bool)
    moving[:, :, :30] = True
    vx[moving] += 0.5  # the compacted zone: fast, and excluded by its total displacement
    # a few resting points with wild values (failed subsets at the zone edge)
    wild = rng.random(shape) < 0.02
    vx[wild & ~moving] = 1.0
    dds = xr.Dataset({"vx": (("time", "y", "x"), vx), "vy": (("time", "y", "x"), vy)})
    dds = _with_totals(dds)
    assert speed_noise_floor(dds) == pytest.approx(sigma, rel=0.05)
    with pytest.raises(ValueError, match="too few"):
        speed_noise_floor(dds.isel(x=slice(0, 30)))
    with pytest.raises(KeyError, match="u_total"):
        speed_noise_floor(dds.drop_vars("u_total"))


def test_mobilised_fit_leaves_out_the_resting_points():
    # half of the region ahead of the tip is below the threshold: there the DIC reads
    # noise only, which pulls the paper's line; the mobilised fit does not see it
    pds, dds, alpha, grad_c, _ = make_pair(noise=0.01, grad_c=5e5)
    vy = 0.01 * np.random.default_rng(2).normal(size=dds["vy"].shape)
    dds = _with_totals(dds.assign(vy=(dds["vy"].dims, vy), v=(dds["v"].dims, vy * 1e-3)))
    out = rheology_dataset(pds, dds, window=1)  # the noise of the 1 ms velocities
    assert out.attrs["min_speed_mobilised"] == pytest.approx(5 * 0.01, rel=0.1)
    np.testing.assert_allclose(out["alpha_mobilised"], alpha, rtol=0.03)
    np.testing.assert_allclose(out["threshold_gradient_mobilised"], grad_c, rtol=0.03)
    paper_bias = np.abs(out["alpha"].values / alpha - 1)
    assert np.all(paper_bias > 0.1)
    assert np.all(out["fit_points_mobilised"] < out["fit_points"])
    for name in out.data_vars:
        assert "units" in out[name].attrs
    with pytest.raises(ValueError, match="min_speed"):
        rheology_from_datasets(pds, dds, min_speed="fast")
