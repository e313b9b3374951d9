"""DIC and strain trackers inside a py-pde run, and the PDE-free run_dic."""

import numpy as np
from conftest import storage_tolerance
import pde
import pytest
from pde.trackers.base import TrackerBase
import xarray as xr

from pde_granular.geometry import HeleShawCell
from pde_granular.io.derived import open_stored
from pde_granular.virtual import render_speckles, speckle_pattern
from trackers.dic_tracker import DICTracker, StrainTracker, run_dic

SHAPE = (70, 90)
DT_FRAME = 1e-3
STRAIN = 0.004  # homogeneous stretch along x per frame (du/dx)
SHIFT_V = -0.25  # px per frame along y


def motion(k):
    # frame k: speckles at X + k * (STRAIN (X − 45), SHIFT_V)
    return lambda x, y: (k * STRAIN * (x - 45), k * SHIFT_V + 0 * y)


@pytest.fixture(scope="module")
def film():
    pat = speckle_pattern(SHAPE, seed=3)
    return np.stack([render_speckles(pat, SHAPE, motion(k), bit_depth=8) for k in range(5)])


@pytest.fixture(scope="module")
def cell():
    return HeleShawCell(length=0.07, width=0.06, spacing=0.01, pixel_size=0.5e-3)


def test_trackers_in_a_pde_run(tmp_path, film, cell):
    dic_path = tmp_path / "dic.nc"
    strain_path = tmp_path / "strain.nc"
    dic = DICTracker(film, DT_FRAME, cell, dic_path, subset_radius=12, step=6)
    strain = StrainTracker(dic, strain_path, window_radius=1)
    state = pde.ScalarField(cell.grid, 1.0)
    eq = pde.DiffusionPDE(1e-6)
    eq.solve(state, t_range=4 * DT_FRAME, dt=1e-4, solver="euler", tracker=[dic, strain],
             backend="numpy")
    ps = cell.pixel_size
    with xr.open_dataset(dic_path) as plain:
        # the velocities are derived on reading, from the stored increments
        assert "vx" not in plain and "vy" not in plain
        np.testing.assert_allclose(plain.interval.values, DT_FRAME, rtol=1e-12)
        assert plain.interval.attrs["units"] == "s"
    with open_stored(dic_path) as ds:
        assert ds.sizes["time"] == 4
        np.testing.assert_allclose(ds.time.values, DT_FRAME * np.arange(1, 5), rtol=1e-9)
        for name, unit in (("u", "m"), ("u_total", "m"), ("vx", "m s-1"), ("correlation", "1"),
                           ("converged", "1"), ("x_subset", "m"), ("y_subset", "m")):
            assert ds[name].attrs["units"] == unit, name
            assert ds[name].attrs["long_name"]
        xs_px = ds.x_subset.values / ps - 0.5
        np.testing.assert_allclose(xs_px, np.arange(12, 90 - 12, 6), atol=1e-9)
        assert (ds.converged.values[-1] == 1).mean() > 0.6
        ok = np.isfinite(ds.u_total.values[-1])  # tracked through all four increments
        assert ok.mean() > 0.5
        # truth at the reference grid X after k frames
        X = np.broadcast_to(xs_px[None, :], ok.shape)
        u_total_true = 4 * STRAIN * (X - 45) * ps
        np.testing.assert_allclose(ds.u_total.values[-1][ok], u_total_true[ok], atol=0.02 * ps)
        np.testing.assert_allclose(ds.v_total.values[-1][ok], 4 * SHIFT_V * ps, atol=0.02 * ps)
        ok = ds.converged.values[-1] == 1
        np.testing.assert_allclose(ds.vy.values[-1][ok], SHIFT_V * ps / DT_FRAME, atol=0.01 * ps / DT_FRAME)
    with xr.open_dataset(strain_path) as plain:
        assert "volumetric_rate" not in plain and "volumetric_increment" in plain
    with open_stored(strain_path) as st:
        assert st.sizes["time"] == 4
        # the rate derived on reading against the one the tracker computed from the
        # unrounded displacements: apart by the rounding of the stored increment only
        for name in ("volumetric_rate", "shear_rate"):
            computed = strain.last_result[name].values
            ok = np.isfinite(computed)
            assert ok.mean() > 0.5
            np.testing.assert_allclose(
                st[name].values[-1][ok], computed[ok], rtol=1e-6,
                atol=1.0001 * storage_tolerance("volumetric_increment") / DT_FRAME)
        assert st.volumetric_rate.attrs["units"] == "s-1"
        exx = st.exx_total.values[-1]
        e_true = 4 * STRAIN + 0.5 * (4 * STRAIN) ** 2  # Green-Lagrange of the total stretch
        assert abs(np.nanmedian(exx) - e_true) < 5e-4
        rate = np.nanmedian(st.volumetric_rate.values[-1])
        # per-frame volumetric strain of the increment = du/dx in current coordinates
        inc = STRAIN / (1 + 3 * STRAIN)
        assert abs(rate - inc / DT_FRAME) < 0.5
        # the stored increments are those strains themselves, not the total's
        assert abs(np.nanmedian(st.exx_increment.values[-1]) - (inc + 0.5 * inc**2)) < 5e-4
        # equal up to what the file keeps of each (io.schema)
        np.testing.assert_allclose(
            st.volumetric_increment.values, st.volumetric_rate.values * DT_FRAME, rtol=0,
            atol=1.0001 * (storage_tolerance("volumetric_increment")
                           + storage_tolerance("volumetric_rate") * DT_FRAME))
        for name in set(st.data_vars) - {"interval"}:
            assert st[name].attrs["units"] in ("1", "s-1"), name
            assert ("increment" in name) != ("total" in name) or name.endswith("_rate"), name
    assert dic.last_result is not None and dic.last_result.u.attrs["units"] == "m"
    assert strain.last_result is not None


def test_not_registered_by_name_but_default_constructible():
    # a tracker that needs a film cannot be built from a name: none is registered
    assert DICTracker not in TrackerBase._subclasses.values()
    assert StrainTracker not in TrackerBase._subclasses.values()
    t = DICTracker()
    with pytest.raises(ValueError, match="frames"):
        t.initialize(pde.ScalarField(pde.UnitGrid([3])))
    StrainTracker()


def test_run_dic_without_pde(tmp_path, film, cell):
    path = tmp_path / "film.nc"
    ds = run_dic(film[:3], DT_FRAME, cell, output=path, progress=False, subset_radius=12, step=6)
    assert ds.sizes["time"] == 2
    mem = run_dic(film[:3], DT_FRAME, cell, progress=False, subset_radius=12, step=6)
    # the file keeps the totals to its declared rounding (5e-8 m)
    np.testing.assert_allclose(mem.u_total.values, ds.u_total.values, equal_nan=True, rtol=0,
                               atol=storage_tolerance("u_total") * 1.0001)
    assert np.nanmax(np.abs(mem.u_total.values - ds.u_total.values)) > 0  # it is rounded
    assert mem.u.attrs["units"] == "m"
    np.testing.assert_allclose(np.nanmedian(ds.v.values), SHIFT_V * cell.pixel_size, atol=0.005 * cell.pixel_size)


def test_channel_pixels_are_excluded_from_the_roi(cell):
    from trackers.dic_tracker import DICSequence

    pat = speckle_pattern(SHAPE, seed=8)
    first = render_speckles(pat, SHAPE, background=0.5)
    second = render_speckles(pat, SHAPE, (0.3, 0.0), background=0.5)
    second[:, :30] = 0.01  # a channel opened near the inlet: dark, no texture
    third = render_speckles(pat, SHAPE, (0.6, 0.0), background=0.5)
    third[:, :30] = 0.01
    seq = DICSequence([first, second, third], DT_FRAME, cell, subset_radius=10, step=5,
                      channel_threshold=0.3)
    seq.start(0)
    seq.advance(1)
    res = seq.advance(2)  # reference = frame 1, whose channel pixels are not material
    col_px = res.x_subset.values / cell.pixel_size - 0.5
    assert np.all(np.isnan(res.u.values[:, col_px < 30]))
    good = col_px > 45
    np.testing.assert_allclose(res.u.values[:, good], 0.3 * cell.pixel_size, atol=0.01 * cell.pixel_size)
