"""Velocities and strain rates derived on reading from the stored increments."""

from __future__ import annotations

import numpy as np
import pytest
import xarray as xr

from pde_granular.io import FrameWriter, VariableSpec
from pde_granular.io.derived import add_derived, open_stored
from pde_granular.io.schema import (DIC_FILE_VARIABLES, INTERVAL, STRAIN_FIGURE_VARIABLES,
                                    STRAIN_VARIABLES, file_variables, subset_coords)

# records 1 ms apart, then one 3 ms pair (a tracker that skipped frames)
INTERVALS = np.array([1e-3, 1e-3, 3e-3, 1e-3, 1e-3])


def _write(path, rng, stored=None):
    y, x = np.arange(4) * 1e-3, np.arange(6) * 1e-3
    specs = dict(DIC_FILE_VARIABLES) if stored is None else stored
    u = rng.normal(scale=1e-5, size=(len(INTERVALS), y.size, x.size))
    u[1, 0, 0] = np.nan  # a subset that was not correlated stays NaN
    with FrameWriter(path, subset_coords(y, x), specs) as w:
        t = 0.0
        for k, dt in enumerate(INTERVALS):
            t += dt
            data = {"u": u[k], "v": -u[k]}
            if INTERVAL in specs:
                data[INTERVAL] = dt
            if "vx" in specs:
                data["vx"] = np.full_like(u[k], 7.0)
            w.append(t, **data)
    return u


def test_velocities_are_the_stored_increments_over_their_interval(tmp_path):
    path = tmp_path / "dic.nc"
    u = _write(path, np.random.default_rng(1))
    with xr.open_dataset(path) as plain:
        assert "vx" not in plain and INTERVAL in plain
        stored_u = plain["u"].values
        # the stored increment is rounded on 2**-24 m (schema), i.e. within 3e-8 m
        np.testing.assert_allclose(stored_u, u, rtol=0, atol=0.5e-7)
    expected = stored_u / INTERVALS[:, None, None]
    with open_stored(path) as ds:
        vx = ds["vx"]
        assert vx.dtype == np.float32 and vx.attrs["units"] == "m s-1"
        assert "u / interval" in vx.attrs["comment"]
        np.testing.assert_allclose(vx.values, expected, rtol=1e-6, equal_nan=True)
        np.testing.assert_allclose(ds["vy"].values, -expected, rtol=1e-6, equal_nan=True)
        assert np.isnan(vx.values[1, 0, 0])
        # a record, a range with a step, a point: each divided by its own interval
        np.testing.assert_allclose(vx.isel(time=2).values, expected[2], rtol=1e-6)
        np.testing.assert_allclose(vx.isel(time=slice(1, 5, 2), x_subset=3).values,
                                   expected[1:5:2, :, 3], rtol=1e-6, equal_nan=True)
        assert float(vx[3, 2, 1]) == pytest.approx(expected[3, 2, 1], rel=1e-6)
        np.testing.assert_allclose(vx.sel(time=slice(0.004, 0.006)).values, expected[2:4],
                                   rtol=1e-6)
    with open_stored(path, chunks={"time": 2}) as lazy:
        assert lazy["vx"].chunks is not None
        np.testing.assert_allclose(lazy["vx"].values, expected, rtol=1e-6, equal_nan=True)
    # closed with the dataset: the file can be appended to again at once
    with FrameWriter(path, mode="a") as w:
        w.append(1.0, u=np.zeros((4, 6)), v=np.zeros((4, 6)), interval=1e-3)


def test_a_file_that_stores_the_velocities_keeps_its_own(tmp_path):
    path = tmp_path / "old.nc"
    specs = {name: DIC_FILE_VARIABLES[name] for name in ("u", "v")}
    specs["vx"] = VariableSpec(("time", "y_subset", "x_subset"), "m s-1", "stored velocity", "f4")
    specs[INTERVAL] = DIC_FILE_VARIABLES[INTERVAL]
    _write(path, np.random.default_rng(2), specs)
    with open_stored(path) as ds:
        np.testing.assert_array_equal(ds["vx"].values, 7.0)
        assert "vy" in ds  # not stored: derived
    without = xr.Dataset({"u": (("time", "y", "x"), np.ones((2, 1, 1)))})
    assert add_derived(without) is without  # no interval, nothing to derive


def test_strain_file_stores_the_increments_the_rates_need():
    specs = file_variables({name: STRAIN_VARIABLES.get(name) for name in STRAIN_FIGURE_VARIABLES})
    assert set(specs) == {"volumetric_increment", "gamma_xy_increment", INTERVAL}
    only = file_variables({"volumetric_rate": None})
    assert set(only) == {"volumetric_increment", INTERVAL}
    assert file_variables({"exx_total": STRAIN_VARIABLES["exx_total"]}).keys() == {"exx_total"}
