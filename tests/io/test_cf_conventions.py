"""Every file of a short virtual run passes a CF-1.8 checker (compliance-checker).

Two findings are accepted, each for a reason that a user can check in the file:

* §5.1 asks a coordinate named ``time`` for ``standard_name = "time"``, which CF ties
  to calendar units ("seconds since <date>"); the files store the elapsed time since
  the start of injection in plain seconds, which xarray then keeps as numbers instead
  of decoding it to dates.
* §3.1 knows no unit for a camera pixel: image-resolution fields of the truth are in
  ``px`` (the file's ``pixel_size_x`` converts them to metres).
"""

from __future__ import annotations

import json

import pytest

pytest.importorskip("compliance_checker")

from pde_granular.app.pipeline import run_scene  # noqa: E402
from pde_granular.app.scenes import load_scene  # noqa: E402

SMALL_VIRTUAL = {"cell__length": 0.2, "cell__width": 0.1, "cell__spacing": 0.005,
                 "cell__pixel_size": 0.0025, "time__n_frames": 5, "analyses__subset_radius": 6,
                 "analyses__subset_step": 4, "analyses__figures": False,
                 "analyses__patterns": True,
                 # the forward model's former rheology (full α_B after 10 ms), on which
                 # these few frames grow a channel
                 "virtual__fluidisation_time": 0.01, "virtual__mobility": 1e-6}

ACCEPTED = {
    "§5.1 Independent Latitude, Longitude, Vertical, and Time Axes":
        "Coordinate variable 'time' should have standard_name='time'",
    "§3.1 Units": "are not recognized by UDUNITS",
}


def _findings(path, tmp_path):
    from compliance_checker.runner import CheckSuite, ComplianceChecker

    CheckSuite.load_all_available_checkers()
    out = tmp_path / f"{path.stem}.json"
    ComplianceChecker.run_checker(str(path), ["cf:1.8"], 0, "normal",
                                  output_filename=str(out), output_format="json_new")
    report = next(iter(json.loads(out.read_text()).values()))["cf:1.8"]
    found = []
    for priority in ("high_priorities", "medium_priorities"):
        for item in report[priority]:
            for msg in item["msgs"]:
                accepted = ACCEPTED.get(item["name"])
                if accepted is None or accepted not in msg or (
                        item["name"].startswith("§3.1") and '"px"' not in msg):
                    found.append(f"{priority} {item['name']}: {msg}")
    return found


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("cf") / "run"
    run_scene(load_scene(None, **SMALL_VIRTUAL), out, progress=False)
    return out


def test_every_file_of_a_run_passes_the_cf_checker(run, tmp_path):
    files = sorted(run.rglob("*.nc"))
    assert {p.name for p in files} >= {"results.nc", "dic.nc", "strain.nc", "compaction.nc",
                                       "rheology.nc", "analysis.nc", "patterns.nc", "truth.nc"}
    problems = {p.name: _findings(p, tmp_path) for p in files}
    assert {name: found for name, found in problems.items() if found} == {}


def test_every_file_carries_the_scene_and_the_versions(run):
    import xarray as xr

    for path in sorted(run.rglob("*.nc")):
        with xr.open_dataset(path) as ds:
            assert ds.attrs["Conventions"] == "CF-1.8", path.name
            assert "scene_injection_p_in" in ds.attrs and "version_py_pde" in ds.attrs, path.name
            for name in list(ds.coords) + list(ds.data_vars):
                assert "units" in ds[name].attrs and "long_name" in ds[name].attrs, (path.name, name)


def test_grid_and_subset_coordinates_stay_apart(run):
    """``xr.merge`` of a grid file and a DIC file keeps both grids as they are.

    With one name for both (``x``, ``y``) the merge aligned the grid and the subset
    centres into their union, NaN wherever one of them had no point.
    """
    import numpy as np
    import xarray as xr

    with xr.open_dataset(run / "results.nc") as res, xr.open_dataset(run / "dic.nc") as dic:
        # the outer join that built the NaN union of two grids named alike
        merged = xr.merge([res, dic], join="outer", compat="override", combine_attrs="override")
        for name, dims in (("pressure", ("time", "x", "y")),
                           ("u", ("time", "y_subset", "x_subset"))):
            source = res if name == "pressure" else dic
            # the times align (the DIC has no record at frame 0), the grids do not
            got = merged[name].sel(time=source["time"])
            assert got.dims == dims and got.shape == source[name].shape
            np.testing.assert_array_equal(got.values, source[name].values)
        for name in ("x_subset", "y_subset"):
            assert dic[name].attrs["units"] == "m" and "subset" in dic[name].attrs["long_name"]
    for name in ("strain.nc", "compaction.nc"):
        with xr.open_dataset(run / name) as ds:
            assert {"x_subset", "y_subset"} <= set(ds.dims) and not {"x", "y"} & set(ds.dims)


def test_truth_increments_sit_on_the_dic_subset_centres(run):
    """The truth keeps its frame-to-frame displacements at the pixels the run's DIC
    correlated, read from the DIC file's own coordinates."""
    import numpy as np
    import xarray as xr

    with xr.open_dataset(run / "dic.nc") as dic, \
            xr.open_dataset(run / "virtual" / "truth.nc") as truth:
        pixel = float(truth.attrs["pixel_size_x"])
        cols = np.rint(dic["x_subset"].values / pixel - 0.5).astype(int)
        rows = np.rint(dic["y_subset"].values / pixel - 0.5).astype(int)
        assert truth["displacement_x_image"].dims == ("time", "row_sample", "col_sample")
        np.testing.assert_array_equal(truth["row_sample"].values, rows)
        np.testing.assert_array_equal(truth["col_sample"].values, cols)
        assert truth["channel_mask_image"].dims == ("time", "row", "col")
