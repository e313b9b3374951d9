"""A run with a virtual experiment and in-loop DIC, stopped and resumed, equals the
uninterrupted run: pressure, DIC, strain and compaction files, and the summary."""

from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from pde_granular.io.checkpoint import ResumeError, read_manifest
from pde_granular.io.derived import open_stored
from pde_granular.app.pipeline import checkpoint_blockers, plan_components, run_scene
from pde_granular.app.scenes import load_scene

EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "scenes"
SMALL = {"cell__length": 0.2, "cell__width": 0.1, "cell__spacing": 0.005,
         "cell__pixel_size": 0.0025, "time__n_frames": 12, "analyses__subset_radius": 8,
         "analyses__subset_step": 3, "analyses__figures": False,
         "analyses__strain_variables": "all",
         # the forward model's former rheology (full α_B after 10 ms), on which these
         # few frames grow a channel
         "virtual__fluidisation_time": 0.01, "virtual__mobility": 1e-6}


def _stop_at_commit(monkeypatch, frame):
    """Interrupt the run at `frame` after its records were appended, before the commit
    (the worst moment: the files hold a record the checkpoint does not know)."""
    import trackers.checkpoint as ckpt

    original = ckpt.commit_frame

    def commit(output, k, *args, **kwargs):
        if k == frame:
            raise KeyboardInterrupt(f"stopped at frame {k}")
        return original(output, k, *args, **kwargs)

    monkeypatch.setattr(ckpt, "commit_frame", commit)


def test_stopped_virtual_dic_run_resumes_to_the_uninterrupted_files(tmp_path, monkeypatch):
    scene = load_scene(None, **SMALL)
    ref = run_scene(scene, tmp_path / "ref", progress=False)

    cut = tmp_path / "cut"
    with monkeypatch.context() as m:
        _stop_at_commit(m, 7)
        with pytest.raises(KeyboardInterrupt):
            run_scene(scene, cut, progress=False)
    manifest = read_manifest(cut)
    assert manifest["status"] == "failed" and manifest["last_frame"] == 6
    with xr.open_dataset(cut / "dic.nc") as partial:  # frame 7 appended, not committed
        assert partial.sizes["time"] == 7

    # the forward run is reopened, not redone
    import pde_granular.virtual.experiment as experiment

    def refuse(*args, **kwargs):
        raise AssertionError("the finished virtual experiment was run again")

    with monkeypatch.context() as m:
        m.setattr(experiment, "run_virtual_experiment", refuse)
        resumed = run_scene(scene, cut, progress=False, resume=True)

    for name, variables in (("results.nc", ("pressure", "channel_mask", "porosity")),
                            ("dic.nc", ("u", "v", "u_total", "v_total", "vx", "interval", "correlation")),
                            ("strain.nc", ("exx_total", "eyy_total", "exy_increment",
                                           "volumetric_increment", "volumetric_rate")),
                            ("compaction.nc", ("front_depth", "zone_area", "front_speed",
                                               "compacted_zone"))):
        # the velocities and strain rates as readers get them (derived from the stored
        # increments), so that a resumed run's interval is checked too
        with open_stored(ref.output / name) as a, open_stored(cut / name) as b:
            assert a.sizes == b.sizes, name
            np.testing.assert_array_equal(a["time"].values, b["time"].values)
            for var in variables:  # round-off relative to the field's scale
                expected = a[var].values.astype(float)
                scale = np.nanmax(np.abs(expected)) if np.isfinite(expected).any() else 0.0
                np.testing.assert_allclose(b[var].values, expected, rtol=0, atol=1e-12 * scale,
                                           err_msg=f"{name}:{var}")
    with xr.open_dataset(ref.output / "compaction.nc") as a, \
            xr.open_dataset(cut / "compaction.nc") as b:
        assert a.attrs["mean_front_speed"] == pytest.approx(b.attrs["mean_front_speed"], rel=1e-12)
    truth_ref, truth_cut = ref.measurements["truth"], resumed.measurements["truth"]
    for key in ("mask_iou_min", "pressure_error", "dic_rms_px", "front_error_max_m"):
        assert truth_cut[key] == pytest.approx(truth_ref[key], rel=1e-9, abs=1e-15), key
    manifest = read_manifest(cut)
    assert manifest["status"] == "complete" and manifest["resumed"][0]["after_frame"] == 6


def test_run_stopped_before_its_first_commit_starts_over(tmp_path, monkeypatch):
    scene = load_scene(None, **{**SMALL, "time__n_frames": 4})
    with monkeypatch.context() as m:
        _stop_at_commit(m, 0)
        with pytest.raises(KeyboardInterrupt):
            run_scene(scene, tmp_path, progress=False)
    result = run_scene(scene, tmp_path, progress=False, resume=True)
    assert read_manifest(tmp_path)["status"] == "complete"
    with xr.open_dataset(result.files["dic"]) as dic:
        assert dic.sizes["time"] == 3


def _stop_compaction_at(monkeypatch, t_stop):
    from trackers.analysis_trackers import CompactionTracker

    original = CompactionTracker.handle

    def handle(self, field, t):
        if t >= t_stop:
            raise KeyboardInterrupt(f"stopped at t = {t}")
        return original(self, field, t)

    monkeypatch.setattr(CompactionTracker, "handle", handle)


@pytest.mark.parametrize("kind", ["advected with the DIC velocity", "DIC only"])
def test_runs_without_checkpoints_resume_by_starting_over(kind, tmp_path, monkeypatch):
    if kind == "DIC only":
        scene = load_scene(EXAMPLES / "dic_only.toml", **SMALL)
    else:
        scene = load_scene(None, **SMALL, material__velocity="dic")
    plan = plan_components(scene)
    assert checkpoint_blockers(scene, plan)
    ref = run_scene(scene, tmp_path / "ref", progress=False)
    cut = tmp_path / "cut"
    with monkeypatch.context() as m:
        _stop_compaction_at(m, 5e-3)
        with pytest.raises(KeyboardInterrupt):
            run_scene(scene, cut, progress=False)
    assert read_manifest(cut)["status"] == "failed"
    assert not (cut / "checkpoint.npz").exists()

    import pde_granular.virtual.experiment as experiment

    def refuse(*args, **kwargs):
        raise AssertionError("the finished virtual experiment was run again")

    with monkeypatch.context() as m:
        m.setattr(experiment, "run_virtual_experiment", refuse)
        run_scene(scene, cut, progress=False, resume=True)
    manifest = read_manifest(cut)
    assert manifest["status"] == "complete" and manifest["restarted"]
    for name in ("dic.nc", "compaction.nc") + (("results.nc",) if plan["pressure"] else ()):
        with xr.open_dataset(ref.output / name) as a, xr.open_dataset(cut / name) as b:
            assert a.sizes == b.sizes and set(a.data_vars) == set(b.data_vars), name
            for var in a.data_vars:  # round-off aside (see test_cli_resume)
                expected = a[var].values.astype(float)
                scale = np.nanmax(np.abs(expected)) if np.isfinite(expected).any() else 0.0
                np.testing.assert_allclose(b[var].values, expected, rtol=0, atol=1e-9 * scale,
                                           err_msg=f"{name}:{var}")


def test_resume_refuses_a_changed_scene(tmp_path, monkeypatch):
    scene = load_scene(None, **{**SMALL, "time__n_frames": 6})
    with monkeypatch.context() as m:
        _stop_at_commit(m, 3)
        with pytest.raises(KeyboardInterrupt):
            run_scene(scene, tmp_path, progress=False)
    other = load_scene(None, **{**SMALL, "time__n_frames": 6, "virtual__seed": 1})
    with pytest.raises(ResumeError, match=r"differences: virtual.seed"):
        run_scene(other, tmp_path, progress=False, resume=True)
