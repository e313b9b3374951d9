"""Every figure renders headless from small stored NetCDF files; clear errors otherwise."""

import numpy as np
import pytest
import xarray as xr
from matplotlib.figure import Figure

from pde_granular import analytic_pressure_1d
from pde_granular.app.figures import (
    FIGURES,
    figure_alpha,
    figure_compaction_front,
    figure_profiles,
    figure_strain_rate_maps,
    figure_velocity_gradient_maps,
    save_all_figures,
)
from pde_granular.io.netcdf import FrameWriter, VariableSpec

L, W, H = 0.1, 0.04, 2e-3
P_IN, D = 1e5, 0.05
TIMES = np.arange(1, 7) * 1e-3
PNG = b"\x89PNG"


def write_pressure(path, with_laplace=True):
    gx = (np.arange(int(L / H)) + 0.5) * H
    gy = (np.arange(int(W / H)) + 0.5) * H
    specs = {
        "pressure": VariableSpec(("time", "x", "y"), "Pa", "pressure"),
        "channel_mask": VariableSpec(("time", "x", "y"), "1", "channel", "i1"),
        "diffusivity": VariableSpec(("time",), "m2 s-1", "diffusivity"),
    }
    if with_laplace:
        specs["laplace_pressure"] = VariableSpec(("time", "x", "y"), "Pa", "Laplace")
    w = FrameWriter(path, {"x": (gx, "m", "x"), "y": (gy, "m", "y")}, specs,
                    {"p_in": P_IN, "length": L, "width": W, "gap": 1e-3})
    for k, t in enumerate(TIMES):
        p = analytic_pressure_1d(gx, t, L, D, P_IN)[:, None] * np.ones(gy.size)
        mask = np.zeros(p.shape, np.int8)
        mask[: 2 + 2 * k, 8:12] = 1
        p[mask.astype(bool)] = P_IN
        data = {"pressure": p, "channel_mask": mask, "diffusivity": D}
        if with_laplace:
            data["laplace_pressure"] = P_IN * (1 - gx[:, None] / L) * np.ones(gy.size)
        w.append(t, **data)
    w.close()
    return xr.open_dataset(path)


def write_dic(path, times=TIMES, scale=1.0):
    step = 3 * 0.7e-3
    x = np.arange(5e-3, L - 5e-3, step)
    y = np.arange(5e-3, W - 5e-3, step)
    names = ["u", "v", "u_total", "v_total", "vx", "vy", "volumetric_rate", "shear_rate",
             "correlation"]
    units = {"u": "m", "v": "m", "u_total": "m", "v_total": "m", "vx": "m s-1",
             "vy": "m s-1", "volumetric_rate": "s-1", "shear_rate": "s-1", "correlation": "1"}
    w = FrameWriter(path, {"y": (y / scale, "m", "y"), "x": (x / scale, "m", "x")},
                    {n: VariableSpec(("time", "y", "x"), units[n], n) for n in names})
    rng = np.random.default_rng(0)
    for k, t in enumerate(times):
        front = 0.02 + 15.0 * t  # compaction front moving at 15 m/s, outlet at 6 ms
        vx = np.where(x[None, :] < front, 0.2 * (1 - x[None, :] / L), 0.0) * np.ones((y.size, 1))
        vx = vx + 0.01 * rng.random(vx.shape)
        vy = 0.01 * rng.normal(size=vx.shape)
        w.append(t, u=vx * 1e-3, v=vy * 1e-3, vx=vx, vy=vy,
                 u_total=vx * 1e-3 * (k + 1), v_total=vy * 1e-3,
                 volumetric_rate=-np.gradient(vx, axis=1) / step,
                 shear_rate=np.gradient(vy, axis=1) / step, correlation=np.ones_like(vx))
    w.close()
    return xr.open_dataset(path)


@pytest.fixture
def stored(tmp_path):
    return write_pressure(tmp_path / "pressure.nc"), write_dic(tmp_path / "dic.nc")


def test_save_all_figures_writes_every_png(stored, tmp_path):
    pds, dds = stored
    written = save_all_figures(pds, dds, outdir=tmp_path / "figs", dpi=50)
    assert set(written) == set(FIGURES)
    for path in written.values():
        assert path.read_bytes()[:4] == PNG and path.stat().st_size > 2000


@pytest.mark.parametrize("name", sorted(FIGURES))
def test_each_figure_function_returns_a_figure(stored, name):
    pds, dds = stored
    func, _ = FIGURES[name]
    fig = func(pds, dds, None)
    assert isinstance(fig, Figure) and fig.axes


def test_without_dic_only_pressure_figures_and_clear_errors(tmp_path):
    pds = write_pressure(tmp_path / "pressure.nc", with_laplace=False)
    written = save_all_figures(pds, None, outdir=tmp_path / "figs", dpi=50)
    assert set(written) == {"fig_A_profiles", "fig_B_characteristic_depths"}
    for name, (func, needs_dic) in FIGURES.items():
        if needs_dic:
            with pytest.raises(ValueError, match="had no DIC"):
                func(pds, None, None)


def test_mismatched_grids_and_times_raise(tmp_path):
    pds = write_pressure(tmp_path / "pressure.nc")
    in_px = write_dic(tmp_path / "dic_px.nc", scale=0.7e-3)  # coordinates in px
    with pytest.raises(ValueError, match="mismatched grids"):
        figure_velocity_gradient_maps(pds, in_px)
    with pytest.raises(ValueError, match="mismatched grids"):
        save_all_figures(pds, in_px, outdir=tmp_path / "figs")
    shifted = write_dic(tmp_path / "dic_t.nc", times=TIMES + 0.5e-3)
    with pytest.raises(ValueError, match="mismatched times"):
        figure_alpha(pds, shifted)
    with pytest.raises(ValueError, match="mismatched times"):
        figure_strain_rate_maps(pds, shifted)


def test_figures_from_a_precomputed_analysis_file(stored, tmp_path):
    from trackers.compaction import compaction_from_dataset
    from trackers.coupling import rheology_from_datasets

    pds, dds = stored
    comp = compaction_from_dataset(dds)
    assert np.isfinite(comp.attrs["compaction_time"])
    rheo = rheology_from_datasets(pds, dds, compaction_time=comp.attrs["compaction_time"])
    analysis = xr.merge([comp[["front_depth"]], rheo], combine_attrs="drop")
    analysis.attrs["compaction_time"] = comp.attrs["compaction_time"]
    analysis.to_netcdf(tmp_path / "analysis.nc")
    stored_analysis = xr.open_dataset(tmp_path / "analysis.nc")
    # with the analysis file these need no DIC data
    assert isinstance(figure_compaction_front(None, None, stored_analysis), Figure)
    assert isinstance(figure_alpha(pds, None, stored_analysis), Figure)
    fig = figure_profiles(pds, times=[2e-3, 5e-3])
    assert len(fig.axes[0].lines) >= 4


def jumping_channel(n=16, jump_after=8):
    """Pressure and DIC records whose channel tip creeps one 2 mm cell every fourth
    frame and jumps 10 cells (2 cm) after frame ``jump_after``; the totals stay
    below the 70 µm threshold (no compaction front, so no t_c)."""
    gx = (np.arange(int(L / H)) + 0.5) * H
    gy = (np.arange(int(W / H)) + 0.5) * H
    times = np.arange(1, n + 1) * 1e-3
    cells = 10 + np.arange(n) // 4 + 10 * (np.arange(n) > jump_after)
    mask = np.zeros((n, gx.size, gy.size), np.int8)
    for k, c in enumerate(cells):
        mask[k, :c, 8:12] = 1
    p = P_IN * (1 - gx / L)[None, :, None] * np.ones((n, 1, gy.size))
    pds = xr.Dataset({"pressure": (("time", "x", "y"), p),
                      "channel_mask": (("time", "x", "y"), mask)},
                     coords={"time": times, "x": gx, "y": gy},
                     attrs={"p_in": P_IN, "length": L, "width": W})
    x = np.arange(5e-3, L - 5e-3, 2.1e-3)
    y = np.arange(5e-3, W - 5e-3, 2.1e-3)
    u = 1e-4 * np.ones((n, y.size, x.size))  # 0.1 mm per frame down the gradient
    dds = xr.Dataset({name: (("time", "y", "x"), value) for name, value in
                      (("u", u), ("v", 0 * u), ("vx", u / 1e-3), ("vy", 0 * u),
                       ("u_total", 0.1 * u), ("v_total", 0 * u))},
                     coords={"time": times, "y": y, "x": x},
                     attrs={"pixel_size_m": 0.7e-3, "frame_interval_s": 1e-3})
    return pds, dds, gx[cells - 1]


def test_stick_slip_figure_shows_the_tip_jump():
    from pde_granular.app.figures import figure_stick_slip

    pds, dds, tips = jumping_channel()
    fig = figure_stick_slip(pds, dds, None)
    title = fig.axes[0].get_title()
    # frame 8 (t = 9 ms) is the last before the jump; no t_c: the whole run searched
    assert "stick-slip event" in title and "t = 9 ms" in title
    assert f"x = {tips[8] * 100:.1f} cm" in title
    # six snapshots k-2 .. k+3, each labelled with its time; C_dir = 1 (along -grad P)
    labels = [ax.get_ylabel() for ax in fig.axes if ax.get_ylabel().startswith("t = ")]
    assert labels == [f"t = {t} ms\ny (cm)" for t in range(7, 13)]
    calm = figure_stick_slip(jumping_channel(jump_after=99)[0], dds, None)
    assert "no tip jump" in calm.axes[0].get_title()


def test_velocity_profile_figures_read_the_10_ms_mean():
    from pde_granular.app.figures import figure_transverse_profiles, figure_velocity_profiles

    pds, dds, _ = jumping_channel(n=24)
    # alternate 0 and 2x the speed between frames: the 10 ms mean is the speed itself
    sign = xr.DataArray(np.where(np.arange(24) % 2 == 0, 0.0, 2.0), dims="time")
    dds = dds.assign(vx=dds["vx"] * sign)
    fig = figure_velocity_profiles(pds, dds, None, times=[12e-3])
    line = fig.axes[0].get_lines()[0]
    np.testing.assert_allclose(line.get_ydata(), 0.1, rtol=1e-12)
    assert "10 ms mean" in fig.axes[0].get_ylabel()
    fig = figure_transverse_profiles(pds, dds, None, times=[12e-3])
    np.testing.assert_allclose(fig.axes[0].get_lines()[0].get_ydata(), 0.0, atol=1e-15)
