"""What ``virtual/truth.nc`` keeps where, and the rounding of stored values.

The sampled truth is checked against a second forward run that keeps every pixel
and frame (same seed: the model does not depend on what is written), the rounding
against netCDF4 writing and reading real data.
"""

from __future__ import annotations

import netCDF4
import numpy as np
import pytest
import xarray as xr

from pde_granular.io.schema import (TRUTH_SPARSE_FIELDS, digits_for, truth_file_schema,
                                    PRESSURE_ROUNDING)
from pde_granular.virtual.experiment import run_virtual_experiment

SMALL = dict(p_in=150e3, n_frames=7, length=0.1, width=0.05, spacing=0.005,
             pixel_size=0.0025, progress=False, write_frames=False)


@pytest.fixture(scope="module")
def truths(tmp_path_factory):
    base = tmp_path_factory.mktemp("truth")
    full = run_virtual_experiment(base / "full", **SMALL)
    rows, cols = np.arange(3, 20, 4), np.arange(2, 40, 3)
    sparse = run_virtual_experiment(base / "sparse", truth_points=(rows, cols),
                                    truth_fields_every=3, truth_displacement_every=4, **SMALL)
    return full, sparse, rows, cols


def test_sampled_increments_equal_the_complete_truth_at_those_pixels(truths):
    full, sparse, rows, cols = truths
    with xr.open_dataset(full.truth_path) as f, xr.open_dataset(sparse.truth_path) as s:
        for name in ("displacement_x_image", "displacement_y_image"):
            assert s[name].dims == ("time", "row_sample", "col_sample")
            np.testing.assert_array_equal(s[name].values, f[name].values[:, rows][:, :, cols])
            picked = s[name].sel(row_sample=rows[1:3], col_sample=cols[::2]).values
            np.testing.assert_array_equal(picked, f[name].sel(row=rows[1:3], col=cols[::2]).values)
        # moving material at the sampled pixels: the comparison is not one of zeros
        assert np.nanmax(np.abs(s["displacement_x_image"].values)) > 1e-3
        np.testing.assert_array_equal(s["channel_mask_image"].values, f["channel_mask_image"].values)


def test_sparse_fields_hold_every_nth_and_the_last_frame(truths):
    full, sparse, _, _ = truths
    kept = [0, 3, 6]
    with xr.open_dataset(full.truth_path) as f, xr.open_dataset(sparse.truth_path) as s:
        assert s.attrs["truth_fields_every"] == 3
        for name in TRUTH_SPARSE_FIELDS:
            values = s[name].values
            np.testing.assert_array_equal(values[kept], f[name].values[kept])
            others = [k for k in range(values.shape[0]) if k not in kept]
            assert np.isnan(values[others]).all(), name
            assert "k % 3 == 0" in s[name].attrs["comment"]
        # the grid's totals at their own cadence: frames 0, 4 and the last
        for name in ("total_displacement_x", "total_displacement_y"):
            values = s[name].values
            np.testing.assert_array_equal(values[[0, 4, 6]], f[name].values[[0, 4, 6]])
            assert np.isnan(values[[1, 2, 3, 5]]).all(), name
            assert "k % 4 == 0" in s[name].attrs["comment"]
        assert s.attrs["truth_displacement_every"] == 4
        # the per-frame fields a check reads stay complete
        for name in ("pressure", "channel_mask", "mobility", "solid_fraction"):
            np.testing.assert_array_equal(s[name].values, f[name].values)
        # the jamming limit holds in every stored frame, within the stored rounding
        rho = s["solid_fraction"].values
        assert not np.isnan(rho).any() and rho.max() <= 0.64 + 1e-4
        np.testing.assert_allclose(rho, sparse.solid_fraction, atol=1e-4)
    # the returned experiment keeps every frame
    np.testing.assert_array_equal(sparse.velocity, full.velocity)


def test_a_run_that_keeps_no_fields_writes_the_same_truth(truths, tmp_path):
    """keep_fields=False holds one frame of the grid fields while it runs: the truth
    file and the masks are those of the run that keeps them all."""
    full, _, _, _ = truths
    lean = run_virtual_experiment(tmp_path / "lean", keep_fields=False,
                                  **{**SMALL, "write_frames": True})
    assert lean.pressure is None and lean.velocity is None and lean.solid_fraction is None
    np.testing.assert_array_equal(lean.channel_masks, full.channel_masks)
    with xr.open_dataset(full.truth_path) as f, xr.open_dataset(lean.truth_path) as s:
        assert set(f.data_vars) == set(s.data_vars)
        for name in f.data_vars:
            np.testing.assert_array_equal(s[name].values, f[name].values, err_msg=name)
        for name in ("bead_area_initial", "bead_area_final", "max_solid_fraction"):
            assert s.attrs[name] == f.attrs[name]
    # reopened without its fields, as a resumed run of the pipeline does
    from pde_granular.virtual.experiment import load_virtual_experiment

    again = load_virtual_experiment(lean.output_dir, keep_fields=False)
    assert again.pressure is None and again.divergence is None and again.velocity is None
    np.testing.assert_array_equal(again.channel_masks, full.channel_masks)
    assert load_virtual_experiment(lean.output_dir).pressure.shape == full.pressure.shape
    # what needs the fields says so
    from pde_granular.virtual.diagnostics import pressure_physics_budget

    with pytest.raises(ValueError, match="keep_fields=False"):
        pressure_physics_budget(again)


def test_truth_points_are_checked(tmp_path):
    with pytest.raises(ValueError, match="truth_points"):
        run_virtual_experiment(tmp_path, truth_points=(np.array([0, 99]), np.array([1])), **SMALL)
    with pytest.raises(ValueError, match="truth_fields_every"):
        run_virtual_experiment(tmp_path, truth_fields_every=0, **SMALL)
    with pytest.raises(ValueError, match="truth_displacement_every"):
        run_virtual_experiment(tmp_path, truth_displacement_every=1.5, **SMALL)


@pytest.mark.parametrize("max_error", [4.0, 0.3, 5e-5, 2.5e-7])
def test_digits_keep_the_stored_value_within_the_allowed_error(tmp_path, max_error):
    """netCDF4 rounds with ``digits_for(e)`` to within ``e`` and not much finer: at
    most 20x (the decimal step is within 10x of ``2 e``, netCDF4's power of two within
    2x of the decimal step)."""
    rng = np.random.default_rng(1)
    values = rng.normal(0.0, 1e4 * max_error, 20000).astype(np.float32)
    path = tmp_path / "q.nc"
    with netCDF4.Dataset(path, "w") as ds:
        ds.createDimension("n", values.size)
        var = ds.createVariable("v", "f4", ("n",), zlib=True,
                                least_significant_digit=digits_for(max_error))
        var[:] = values
    with netCDF4.Dataset(path) as ds:
        stored = ds["v"][:].astype(np.float64)
    error = np.abs(stored - values.astype(np.float64))
    # float32 itself rounds at 6e-8 relative
    assert error.max() <= max_error + 6e-8 * np.abs(values).max()
    assert error.max() > max_error / 20


def test_truth_pressure_digits_follow_p_in():
    for p_in in (1.0, 2e5):
        digits = truth_file_schema(p_in)["pressure"].least_significant_digit
        assert 0.5 * 10.0 ** -digits <= PRESSURE_ROUNDING * p_in < 5 * 10.0 ** -digits
