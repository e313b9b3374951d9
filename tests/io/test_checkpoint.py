"""Run manifest and checkpoints: atomic replacement, commit order, resume checks."""

from __future__ import annotations

import json

import numpy as np
import pytest
import xarray as xr

from pde_granular.io import checkpoint as ck
from pde_granular.io.checkpoint import (
    CHECKPOINT_NAME,
    MANIFEST_NAME,
    ResumeError,
    commit_frame,
    finish_run,
    load_checkpoint,
    read_manifest,
    reopen_writers,
    resume_point,
    start_run,
    write_json_atomic,
    write_npz_atomic,
)
from pde_granular.io.netcdf import FrameWriter, VariableSpec

SCENE = {"injection": {"p_in": 5e4}, "time": {"n_frames": 4, "frame_interval": 1e-3}}


def writer(path):
    return FrameWriter(path, {"x": (np.arange(3.0), "m", "x")},
                       {"pressure": VariableSpec(("time", "x"), "Pa", "p")})


def test_atomic_json_keeps_old_version_when_writing_fails(tmp_path, monkeypatch):
    path = tmp_path / "m.json"
    write_json_atomic(path, {"a": 1})
    with pytest.raises(TypeError, match="cannot store a object in the run manifest"):
        write_json_atomic(path, {"a": object()})
    assert json.loads(path.read_text()) == {"a": 1}

    def broken_savez(fh, **arrays):
        fh.write(b"half")
        raise OSError(28, "No space left on device")

    write_npz_atomic(tmp_path / "c.npz", x=np.arange(3))
    monkeypatch.setattr(ck.np, "savez", broken_savez)
    with pytest.raises(OSError, match="No space left"):
        write_npz_atomic(tmp_path / "c.npz", x=np.arange(5))
    monkeypatch.undo()
    with np.load(tmp_path / "c.npz") as data:
        np.testing.assert_array_equal(data["x"], np.arange(3))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.npz", "m.json"]  # no temporaries


def test_commit_and_load_round_trip(tmp_path):
    out = tmp_path / "run"
    manifest = start_run(out, SCENE, files=["results.nc"], n_frames=4)
    assert manifest["status"] == "running" and manifest["last_frame"] == -1
    assert manifest["versions"]["numpy"] == np.__version__
    w = writer(out / "results.nc")
    state = np.random.default_rng(0).random((7, 3))
    for k in range(2):
        w.append(k * 1e-3, pressure=state[k])
        manifest = commit_frame(out, k, (k + 1) * 1e-3, state + k, porosity=0.4, diffusivity=0.3,
                                records={"results.nc": w}, manifest=manifest, tip=np.array([k, 2 * k]))
    w.close()
    on_disk = read_manifest(out)
    assert on_disk == manifest
    assert on_disk["last_frame"] == 1 and on_disk["last_time"] == 2e-3
    assert on_disk["files"] == {"results.nc": {"records": 2}}
    assert on_disk["scene"] == SCENE and on_disk["n_frames"] == 4
    cp = load_checkpoint(out)
    np.testing.assert_array_equal(cp.state, state + 1)  # exact, not approximately
    assert (cp.t, cp.frame, cp.porosity, cp.diffusivity) == (2e-3, 1, 0.4, 0.3)
    assert cp.records == {"results.nc": 2}
    np.testing.assert_array_equal(cp.extra["tip"], [1, 2])
    done = finish_run(out)
    assert done["status"] == "complete" and "finished" in done
    with pytest.raises(ResumeError, match="already complete; nothing to resume"):
        resume_point(out)


def test_commit_refuses_bad_frames_and_keeps_previous_checkpoint(tmp_path):
    out = tmp_path / "run"
    m = start_run(out, SCENE)
    m = commit_frame(out, 0, 1e-3, np.ones(3), manifest=m)
    bad = np.ones(3)
    bad[1] = np.nan
    with pytest.raises(ValueError, match="`state` of frame 1 has 1 NaN or infinite values; the frame "
                                         "is not committed"):
        commit_frame(out, 1, 2e-3, bad, manifest=m)
    with pytest.raises(ValueError, match="frame 0 was already committed"):
        commit_frame(out, 0, 1e-3, np.ones(3), manifest=m)
    with pytest.raises(ValueError, match="clash with reserved names"):
        commit_frame(out, 1, 2e-3, np.ones(3), manifest=m, records_names=1)
    cp = load_checkpoint(out)
    assert cp.frame == 0 and np.all(cp.state == 1)
    assert read_manifest(out)["last_frame"] == 0
    # a DIC displacement may hold NaN where nothing could be correlated
    commit_frame(out, 1, 2e-3, bad, manifest=m, allow_nonfinite=True)
    assert np.isnan(load_checkpoint(out).state[1])


def test_start_run_refuses_an_unfinished_run(tmp_path):
    out = tmp_path / "run"
    start_run(out, SCENE)
    with pytest.raises(ResumeError, match="holds a run that did not finish .*resume it or choose"):
        start_run(out, SCENE)
    finish_run(out, "failed", error=KeyboardInterrupt())
    m = read_manifest(out)
    assert m["status"] == "failed" and m["error"] == "KeyboardInterrupt: "
    start_run(out, SCENE)  # a failed run may be started over on purpose


def test_resume_point_checks(tmp_path):
    out = tmp_path / "run"
    with pytest.raises(ResumeError, match="has no manifest.json; it is not a run directory"):
        resume_point(out)
    m = start_run(out, SCENE, files=["results.nc"])
    with pytest.raises(ResumeError, match="no checkpoint.npz: no frame was committed"):
        resume_point(out)
    w = writer(out / "results.nc")
    for k in range(3):
        w.append(k, pressure=np.full(3, k))
        m = commit_frame(out, k, k + 1.0, np.full(3, k + 0.5), records={"results.nc": w}, manifest=m)
    w.close()
    other = {"injection": {"p_in": 6e4}, "time": SCENE["time"]}
    with pytest.raises(ResumeError, match=r"differences: injection.p_in\)"):
        resume_point(out, scene=other)
    point = resume_point(out, scene=SCENE)
    state, t, frame, *_ = point
    assert frame == 2 and t == 3.0 and np.all(state == 2.5)
    # the file lost records it had committed (replaced by hand)
    w = writer(out / "results.nc")
    w.append(0, pressure=np.zeros(3))
    w.close()
    with pytest.raises(ResumeError, match="holds 1 records but 3 were committed"):
        resume_point(out)
    (out / "results.nc").unlink()
    with pytest.raises(ResumeError, match="results.nc is missing; 3 committed record"):
        resume_point(out)


def test_checkpoint_ahead_of_manifest_is_followed(tmp_path):
    """A crash between the checkpoint and the manifest replacement."""
    out = tmp_path / "run"
    m = start_run(out, SCENE, files=["results.nc"])
    w = writer(out / "results.nc")
    for k in range(2):
        w.append(k, pressure=np.full(3, k))
        old = read_manifest(out)
        m = commit_frame(out, k, k + 1.0, np.full(3, float(k)), records={"results.nc": w}, manifest=m)
    w.close()
    write_json_atomic(out / MANIFEST_NAME, old)  # the manifest of frame 0 only
    point = resume_point(out)
    assert point.frame == 1 and point.records == {"results.nc": 2}
    assert finish_run(out, "failed", error="stopped")["last_frame"] == 1


def test_reopen_writers_overwrites_uncommitted_record(tmp_path):
    """A crash between append and checkpoint leaves one record too many."""
    out = tmp_path / "run"
    m = start_run(out, SCENE, files=["results.nc"])
    w = writer(out / "results.nc")
    for k in range(3):
        w.append(k, pressure=np.full(3, k))
        if k < 2:
            m = commit_frame(out, k, k + 1.0, np.zeros(3), records={"results.nc": w}, manifest=m)
    w.close()  # record 2 was written, never committed
    finish_run(out, "failed", error="killed")
    writers = reopen_writers(out)
    assert read_manifest(out)["status"] == "running"
    assert read_manifest(out)["resumed"][0]["after_frame"] == 1
    assert writers["results.nc"].n_frames == 2
    writers["results.nc"].append(2, pressure=np.full(3, 20.0))
    writers["results.nc"].close()
    with xr.open_dataset(out / "results.nc") as ds:
        np.testing.assert_array_equal(ds["pressure"].values[:, 0], [0, 1, 20])
    assert (out / CHECKPOINT_NAME).is_file()
