"""Each example scene builds only what it needs; the parts left out cost nothing."""

from pathlib import Path

import pytest

from pde_granular.app.pipeline import plan_components, run_scene
from pde_granular.app.scenes import load_scene

EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "scenes"


def _forbid(monkeypatch, target: str, name: str):
    import importlib

    module = importlib.import_module(target)

    def refuse(*args, **kwargs):
        raise AssertionError(f"{target}.{name} was built although the scene does not need it")

    monkeypatch.setattr(module, name, refuse)


EXPECTED = {
    "default": {"virtual_experiment", "segmentation", "pressure", "diffusion", "porosity_update",
                "laplace", "profiles", "dic", "strain", "compaction_zone", "rheology", "figures"},
    "pressure_synthetic": {"pressure", "diffusion", "porosity_update", "laplace", "profiles", "figures"},
    "pressure_from_masks": {"pressure", "diffusion", "porosity_update", "laplace", "profiles", "figures"},
    "dic_only": {"virtual_experiment", "segmentation", "dic", "strain", "compaction_zone", "figures"},
    "paper_scale": {"virtual_experiment", "segmentation", "pressure", "diffusion", "porosity_update",
                    "laplace", "profiles", "dic", "strain", "compaction_zone", "rheology", "figures"},
}


def _scene(name, **overrides):
    path = None if name == "default" else EXAMPLES / f"{name}.toml"
    return load_scene(path, **overrides)


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_plan_lists_exactly_the_needed_components(name):
    plan = plan_components(_scene(name))
    assert {k for k, on in plan.items() if on} == EXPECTED[name]


SMALL_VIRTUAL = {"cell__length": 0.2, "cell__width": 0.1, "cell__spacing": 0.005,
                 "cell__pixel_size": 0.0025, "time__n_frames": 5, "analyses__subset_radius": 6,
                 "analyses__subset_step": 4, "analyses__figures": False,
                 # the ideal camera: these tests hold the stages to the exact truth
                 "virtual__camera": "ideal", "virtual__noise": 0.005, "virtual__blur": 0.0,
                 # the forward model's former rheology (full α_B after 10 ms), on which
                 # these few frames grow a channel
                 "virtual__fluidisation_time": 0.01, "virtual__mobility": 1e-6}


@pytest.mark.parametrize("name", ["pressure_synthetic", "pressure_from_masks"])
def test_pressure_scenes_build_no_dic_no_transport(name, tmp_path, monkeypatch):
    _forbid(monkeypatch, "trackers.dic_tracker", "DICTracker")
    _forbid(monkeypatch, "trackers.dic_tracker", "run_dic")
    _forbid(monkeypatch, "pde_granular.virtual.experiment", "run_virtual_experiment")
    _forbid(monkeypatch, "pde_granular.pdes._kernels", "make_advection_compaction_kernel")
    overrides = {"time__n_frames": 4, "analyses__figures": False}
    if name == "pressure_synthetic":
        overrides.update(cell__length=0.1, cell__width=0.04)
    result = run_scene(_scene(name, **overrides), tmp_path, progress=False)
    assert result.results.exists() and "dic" not in result.files


def test_dic_only_scene_builds_no_pressure(tmp_path, monkeypatch):
    # the virtual experiment simulates its own pressure to render the film; the
    # analysis of the film must not
    _forbid(monkeypatch, "pde_granular.app.solver_choice", "choose_solver")
    _forbid(monkeypatch, "pde_granular.references.steady", "steady_pressure")
    _forbid(monkeypatch, "trackers.channel_mask", "ChannelMaskTracker")
    _forbid(monkeypatch, "trackers.storage", "PressureStorageTracker")
    _forbid(monkeypatch, "trackers.coupling", "rheology_dataset")
    result = run_scene(_scene("dic_only", **SMALL_VIRTUAL), tmp_path, progress=False)
    assert result.results is None
    for name in ("dic", "strain", "compaction"):
        assert result.files[name].exists()
    assert "rheology" not in result.files


def test_default_scene_without_velocity_compiles_no_transport(tmp_path, monkeypatch):
    _forbid(monkeypatch, "pde_granular.pdes._kernels", "make_advection_compaction_kernel")
    _forbid(monkeypatch, "trackers.velocity", "VelocityTracker")
    result = run_scene(_scene("default", **SMALL_VIRTUAL), tmp_path, progress=False)
    assert result.files["dic"].exists() and result.results.exists()
    assert result.measurements["truth"]["mask_iou_min"] >= 0.98
    import xarray as xr

    with xr.open_dataset(result.files["rheology"]) as rheo:
        assert {"alpha", "threshold_gradient", "alpha_mobilised"} <= set(rheo.data_vars)
        assert all("units" in rheo[name].attrs for name in rheo.data_vars)
        assert rheo.attrs["min_speed_mobilised"] > 0


def test_dic_on_a_local_cluster_matches_the_serial_run(tmp_path):
    pytest.importorskip("distributed")
    import numpy as np
    import xarray as xr

    small = {**SMALL_VIRTUAL, "time__n_frames": 6, "analyses__block_size": 2}
    serial = run_scene(_scene("dic_only", **small), tmp_path / "serial", progress=False)
    dask = run_scene(_scene("dic_only", **small, analyses__scheduler="local"), tmp_path / "dask",
                     progress=False)
    with xr.open_dataset(serial.files["dic"]) as a, xr.open_dataset(dask.files["dic"]) as b:
        assert a.sizes == b.sizes
        pixel = 0.0025
        for name in ("u", "v", "u_total", "v_total"):
            x, y = a[name].values, b[name].values
            both = np.isfinite(x) & np.isfinite(y)
            assert both.sum() > 200, name
            assert np.mean(np.isfinite(x) != np.isfinite(y)) < 0.02, name
            # blocks start cold, the serial chain is warm-started throughout: the two
            # agree to 1e-5 px (median), and within 1e-3 px except at 1-3 % of the points,
            # subsets by the channel edge that settle differently from another start
            differ = np.abs(x[both] - y[both]) > 1e-3 * pixel
            assert differ.mean() < 0.03, name
            assert np.median(np.abs(x[both] - y[both])) < 1e-5 * pixel, name
    for name in ("strain", "compaction"):
        assert dask.files[name].exists()


def test_rheology_of_a_run_that_stores_every_other_frame(tmp_path):
    import numpy as np
    import xarray as xr

    # 50 kPa: at 200 kPa the forward model moves beads almost everywhere in this small
    # cell, and the rheology stage needs resting DIC points for its noise floor
    scene = _scene("default", **{**SMALL_VIRTUAL, "time__n_frames": 9, "analyses__store_every": 2,
                                 "analyses__figures": True, "injection__p_in": 50e3})
    result = run_scene(scene, tmp_path, progress=False)
    with xr.open_dataset(result.results) as p, xr.open_dataset(result.files["rheology"]) as r, \
            xr.open_dataset(result.files["dic"]) as d:
        assert d.sizes["time"] == 8  # DIC at every frame
        # fits only where the pressure was stored (frames 2, 4, 6, 8)
        np.testing.assert_allclose(r["time"].values, p["time"].values[1:])
    import numpy as np
    import xarray as xr

    from pde_granular.app.compare import restrict_to
    from pde_granular.app.figures import FIGURES

    # every figure, too, pairs DIC (10 ms velocities over all frames) with stored pressures
    assert len(result.figures) == len(FIGURES) == 11
    # the truth comparison matches the stored records by time, not by record number:
    # the truth is independent (finer grid, porosity field, transport terms), so its
    # error is the analysis's real one, but matching by record number is far worse
    truth = result.measurements["truth"]
    with xr.open_dataset(result.results) as p, \
            xr.open_dataset(tmp_path / "virtual" / "truth.nc") as t:
        got = p["pressure"].values
        fine = restrict_to(t["pressure"].values, got.shape[-2:])
        p_in = float(t.attrs["p_in"])
    by_record = np.sqrt(np.mean((got - fine[: len(got)]) ** 2)) / p_in
    assert truth["pressure_truth_refinement"] == 2
    assert truth["pressure_error_rms"] < 0.75 * by_record  # measured: 0.034 against 0.065
    # the manifest counts film frames, committed at the stored ones
    from pde_granular.io.checkpoint import read_manifest

    assert read_manifest(tmp_path)["last_frame"] == 8


def test_dic_only_scene_draws_its_figures_and_names_files_where_they_are(tmp_path):
    from pde_granular.app.figures import WITHOUT_PRESSURE

    overrides = dict(SMALL_VIRTUAL, analyses__figures=True)
    result = run_scene(_scene("dic_only", **overrides), tmp_path, progress=False)
    assert {p.stem for p in result.figures} == set(WITHOUT_PRESSURE)
    assert all(p.exists() for p in result.figures)
    summary = result.summary.read_text()
    assert "`virtual/truth.nc`" in summary
