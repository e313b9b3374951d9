"""Run folders protect themselves, images have one orientation, bad input stops first.

Each test reproduces one way a run used to lose data or give a wrong answer without
an error, from a small scene, and checks what happens now.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import tifffile

from pde_granular.app.cli import main
from pde_granular.app.pipeline import run_scene
from pde_granular.app.plan import check_memory, plan_components
from pde_granular.app.scenes import SceneError, load_scene
from pde_granular.geometry import HeleShawCell
from pde_granular.io.checkpoint import ResumeError, read_manifest
from pde_granular.io.run_folder import LOCK_NAME, RunFolderBusy, RunLock, run_files
from trackers.channel_mask import masks_on_grid

SMALL = """
[scene]
name = "small"
[cell]
length = 0.1
width = 0.04
spacing = 0.005
[time]
n_frames = {n_frames}
[frames]
source = "synthetic"
[analyses]
figures = false
"""


def _scene_file(tmp_path: Path, n_frames: int = 6, extra: str = "") -> Path:
    path = tmp_path / "small.toml"
    path.write_text(SMALL.format(n_frames=n_frames) + extra)
    return path


# long enough (a Laplace solve on 25 600 cells per frame) for a second process to meet it
SLOW = """
[scene]
name = "slow"
[cell]
length = 0.5
width = 0.32
spacing = 0.0025
[time]
n_frames = 150
[frames]
source = "synthetic"
[analyses]
figures = false
"""


def _slow_scene(tmp_path: Path) -> Path:
    path = tmp_path / "slow.toml"
    path.write_text(SLOW)
    return path


def _digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha1(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


# -- 1. a finished run is never overwritten silently --------------------------------


def test_a_finished_run_survives_a_second_run_unless_overwrite(tmp_path, capsys):
    scene = _scene_file(tmp_path)
    out = tmp_path / "run"
    assert main(["run", str(scene), "--output", str(out), "--no-progress"]) == 0
    before = _digest(out)
    other = _scene_file(tmp_path, n_frames=4)
    assert main(["run", str(other), "--output", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "holds a finished run" in err and "--overwrite" in err
    assert _digest(out) == before  # byte for byte
    assert main(["run", str(other), "--output", str(out), "--no-progress", "--overwrite"]) == 0
    assert read_manifest(out)["scene"]["time"]["n_frames"] == 4
    # nothing of the old run is left beside the new one
    assert {p.name for p in run_files(out)} == {"manifest.json", "checkpoint.npz", "summary.md",
                                                "results.nc", "analysis.nc"}


def test_overwrite_leaves_files_that_are_not_the_runs(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    (out / "results.nc").write_text("old")
    run_scene(load_scene(_scene_file(tmp_path), analyses__profiles=False), out,
              progress=False, overwrite=True)
    assert (out / "notes.txt").read_text() == "mine"


# -- 2. one process per run folder --------------------------------------------------


def test_a_live_lock_is_refused_naming_its_process(tmp_path):
    out = tmp_path / "run"
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        out.mkdir()
        (out / LOCK_NAME).write_text(json.dumps(
            {"pid": holder.pid, "host": os.uname().nodename, "started": "now"}))
        with pytest.raises(RunFolderBusy, match=f"process {holder.pid}"):
            run_scene(load_scene(_scene_file(tmp_path)), out, progress=False)
        with pytest.raises(RunFolderBusy):
            run_scene(load_scene(_scene_file(tmp_path)), out, progress=False, resume=True)
    finally:
        holder.kill()
        holder.wait()
    # its process is gone now: the lock is stale and taken over
    run_scene(load_scene(_scene_file(tmp_path)), out, progress=False)
    assert not (out / LOCK_NAME).exists()
    assert read_manifest(out)["status"] == "complete"


def test_second_process_is_refused_and_the_first_finishes_undisturbed(tmp_path):
    scene = _slow_scene(tmp_path)
    out, alone = tmp_path / "run", tmp_path / "alone"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "pde_granular.app.cli", "run", str(scene), "--no-progress"]
    first = subprocess.Popen(cmd + ["--output", str(out)], env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not (out / LOCK_NAME).exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert (out / LOCK_NAME).exists()
        second = subprocess.run(
            [sys.executable, "-m", "pde_granular.app.cli", "run", "--resume", str(out)],
            env=env, capture_output=True, text=True, timeout=120)
        assert second.returncode == 2
        assert f"in use by process {first.pid}" in second.stderr
        assert "Traceback" not in second.stderr
    finally:
        stdout, stderr = first.communicate(timeout=300)
    assert first.returncode == 0, stderr
    subprocess.run(cmd + ["--output", str(alone)], env=env, check=True, capture_output=True,
                   timeout=300)
    import xarray as xr

    with xr.open_dataset(out / "results.nc") as a, xr.open_dataset(alone / "results.nc") as b:
        assert set(a.variables) == set(b.variables)
        np.testing.assert_array_equal(a["pressure"].values, b["pressure"].values)
    assert read_manifest(out)["status"] == "complete"


def test_output_that_is_a_file_is_one_line(tmp_path, capsys):
    target = tmp_path / "a_file"
    target.write_text("x")
    assert main(["run", str(_scene_file(tmp_path)), "--output", str(target), "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert "is a file, not a directory" in err and "Traceback" not in err


# -- 3, 4. one orientation rule -------------------------------------------------------


def test_square_cell_image_masks_are_rows_and_columns():
    # 20 x 20 grid and 20 x 20 px images: the shape cannot tell the layouts apart
    cell = HeleShawCell(length=0.1, width=0.1, spacing=0.005, pixel_size=0.005)
    image = np.zeros((20, 20), bool)
    image[9:11, :6] = True  # a finger from the inlet (column 0) along x
    grid = masks_on_grid([image], cell, source="mask_images")[0]
    ix, iy = np.nonzero(grid)
    assert ix.min() == 0 and ix.max() == 5 and set(iy) == {9, 10}
    # the same array as grid-layout data is another mask, and only when said so
    as_grid = masks_on_grid([image], cell, source="masks")[0]
    assert not np.array_equal(as_grid, grid)


def test_transposed_mask_images_name_both_shapes():
    cell = HeleShawCell(length=0.35, width=0.16, spacing=0.0025, pixel_size=0.00125)
    transposed = np.zeros((280, 128), bool)
    with pytest.raises(ValueError, match=r"280 x 128 px .* spans 128 x 280 px; it looks transposed"):
        masks_on_grid([transposed], cell, source="mask_images")
    with pytest.raises(ValueError, match=r"shape \(280, 128\) but the grid is \(140, 64\)"):
        masks_on_grid([transposed], cell)


def test_a_mask_folder_at_the_wrong_pixel_size_is_a_scene_error(tmp_path):
    folder = tmp_path / "masks"
    folder.mkdir()
    for k in range(3):
        tifffile.imwrite(folder / f"mask_{k:03d}.tif", np.zeros((128, 280), np.uint8))
    scene = tmp_path / "s.toml"
    scene.write_text('[cell]\nlength = 0.35\nwidth = 0.16\nspacing = 0.0025\n'
                     'pixel_size = 0.0025\n[time]\nn_frames = 3\n'
                     '[frames]\nsource = "masks"\npath = "masks"\n')
    with pytest.raises(SceneError, match=r"128 x 280 px .* spans 64 x 140 px"):
        load_scene(scene)


# -- 5, 8, 9, 10. strict scenes, every problem before any work ------------------------


@pytest.mark.parametrize("overrides,fragment", [
    ({"analyses__laplace": "no"}, "laplace must be true or false"),
    ({"material__update_porosity": "false"}, "update_porosity must be true or false"),
    ({"solver__name": "foo"}, "[solver] name must be one of ['auto', "),
    ({"cell__length": float("inf")}, "length must be a positive, finite number"),
    ({"injection__p_in": float("inf")}, "p_in must be a positive, finite number"),
    ({"solver__tolerance": 0.0}, "tolerance must be a positive"),
    ({"solver__tolerance": -1e-4}, "tolerance must be a positive"),
    ({"cell__spacing": 0.003}, "not a whole number of grid spacings"),
    ({"time__n_frames": 1}, "n_frames must be at least 2"),
])
def test_bad_scene_values_are_scene_errors(overrides, fragment):
    with pytest.raises(SceneError) as err:
        load_scene(None, **overrides)
    assert fragment in str(err.value)


def test_solver_list_names_no_internals():
    with pytest.raises(SceneError) as err:
        load_scene(None, solver__name="foo")
    for internal in ("Solver'", "milstein", "explicit_mpi"):
        assert internal not in str(err.value)


def test_bad_virtual_values_are_reported_together():
    with pytest.raises(SceneError) as err:
        load_scene(None, virtual__noise="loud", virtual__seed=1.5, virtual__bit_depth=0)
    message = str(err.value)
    assert "noise" in message and "seed" in message and "bit_depth" in message


def test_unknown_solver_fails_before_the_virtual_film_is_rendered(tmp_path, capsys, monkeypatch):
    import pde_granular.virtual.experiment as experiment

    def refuse(*args, **kwargs):
        raise AssertionError("the film was rendered before the scene was checked")

    monkeypatch.setattr(experiment, "run_virtual_experiment", refuse)
    assert main(["run", "--output", str(tmp_path / "o"), "--solver", "foo"]) == 2
    assert "[solver] name must be one of" in capsys.readouterr().err


def test_a_scene_too_large_for_memory_is_refused_before_work(tmp_path):
    scene = load_scene(None, cell__pixel_size=1e-5)
    with pytest.raises(SceneError, match=r"GiB.*\[cell\] pixel_size"):
        check_memory(scene, plan_components(scene))
    with pytest.raises(SceneError, match=r"\[cell\] spacing"):
        run_scene(load_scene(None, cell__spacing=1e-5), tmp_path / "o", progress=False)
    assert not (tmp_path / "o").exists()  # refused before the folder was made


def test_implicit_solver_failure_is_a_clear_error(tmp_path, capsys):
    code = main(["run", str(_scene_file(tmp_path)), "--output", str(tmp_path / "o"),
                 "--no-progress", "--solver", "implicit"])
    err = capsys.readouterr().err
    if code == 0:
        pytest.skip("py-pde's implicit solver converged on this scene")
    assert code == 1 and "did not converge" in err and "Traceback" not in err
    assert read_manifest(tmp_path / "o")["status"] == "failed"


# -- 11. faults end cleanly -----------------------------------------------------------


def test_sigterm_marks_the_run_failed_and_resumable(tmp_path):
    scene = _slow_scene(tmp_path)
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "pde_granular.app.cli", "run", str(scene), "--output", str(out),
         "--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        try:
            if read_manifest(out).get("last_frame", -1) >= 3:
                break
        except (OSError, ValueError, ResumeError):
            pass
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=120)
    if proc.returncode == 0:
        pytest.skip("the run finished before the signal arrived")
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and "--resume" in stderr
    manifest = read_manifest(out)
    assert manifest["status"] == "failed"
    assert not (out / LOCK_NAME).exists()
    assert main(["run", "--resume", str(out), "--no-progress"]) == 0
    assert read_manifest(out)["status"] == "complete"


def test_run_lock_is_released_after_a_failure(tmp_path):
    out = tmp_path / "run"
    with pytest.raises(RuntimeError):
        with RunLock(out):
            raise RuntimeError("boom")
    assert not (out / LOCK_NAME).exists()


# -- 7. run metadata that survives a resume ------------------------------------------


def test_solver_statistics_add_up_over_the_pieces_of_a_resumed_run(tmp_path, monkeypatch):
    import xarray as xr

    import trackers.checkpoint as checkpoint

    scene = load_scene(_scene_file(tmp_path, n_frames=12), analyses__laplace=False,
                       analyses__profiles=False)
    whole = tmp_path / "whole"
    run_scene(scene, whole, progress=False)
    handle = checkpoint.CheckpointTracker.handle

    def stop_after_frame_5(self, field, t):
        handle(self, field, t)
        if t > 5.5e-3:
            raise KeyboardInterrupt("stopped on purpose")

    monkeypatch.setattr(checkpoint.CheckpointTracker, "handle", stop_after_frame_5)
    pieces = tmp_path / "pieces"
    with pytest.raises(KeyboardInterrupt):
        run_scene(scene, pieces, progress=False)
    monkeypatch.setattr(checkpoint.CheckpointTracker, "handle", handle)
    run_scene(scene, pieces, progress=False, resume=True)
    with xr.open_dataset(whole / "results.nc") as a, xr.open_dataset(pieces / "results.nc") as b:
        assert a.attrs["solver_steps"] > 6
        for key in ("solver_steps", "solver_rate_evaluations"):
            assert b.attrs[key] == a.attrs[key], key
        np.testing.assert_allclose(b.attrs["solver_estimated_error_sum"],
                                   a.attrs["solver_estimated_error_sum"], rtol=1e-9)
        assert b.attrs["solver_degree_max"] == a.attrs["solver_degree_max"]


def _mask_scene(tmp_path: Path, masks: list[np.ndarray]) -> Path:
    folder = tmp_path / "masks"
    folder.mkdir()
    for k, mask in enumerate(masks):
        tifffile.imwrite(folder / f"mask_{k:03d}.tif", mask)
    scene = tmp_path / "s.toml"
    scene.write_text('[cell]\nlength = 0.1\nwidth = 0.04\nspacing = 0.005\npixel_size = 0.0025\n'
                     f'[time]\nn_frames = {len(masks)}\n[frames]\nsource = "masks"\npath = "masks"\n')
    return scene


def test_nan_float_masks_are_a_scene_error(tmp_path):
    masks = [np.zeros((16, 40), np.float32) for _ in range(3)]
    masks[2][3, 4] = np.nan
    with pytest.raises(SceneError, match="frame 2 contains 1 NaN"):
        load_scene(_mask_scene(tmp_path, masks))


def test_truncated_mask_file_is_a_scene_error(tmp_path):
    masks = [np.zeros((16, 40), np.uint8) for _ in range(3)]
    scene = _mask_scene(tmp_path, masks)
    victim = tmp_path / "masks" / "mask_001.tif"
    victim.write_bytes(victim.read_bytes()[:100])
    with pytest.raises(SceneError, match="mask_001.tif"):
        load_scene(scene)


def test_inverted_masks_are_named_as_such(tmp_path):
    masks = [np.full((16, 40), 255, np.uint8) for _ in range(3)]
    for k, mask in enumerate(masks):
        mask[7:9, : k + 1] = 0
    with pytest.raises(SceneError, match="look inverted"):
        load_scene(_mask_scene(tmp_path, masks))


def test_an_unreachable_scheduler_is_one_line(tmp_path, capsys):
    scene = tmp_path / "dic.toml"
    scene.write_text('[cell]\nlength = 0.2\nwidth = 0.1\nspacing = 0.005\npixel_size = 0.0025\n'
                     '[time]\nn_frames = 3\n[frames]\nsource = "virtual"\n[virtual]\ncamera = "ideal"\n'
                     '[analyses]\npressure = false\ndic = true\nsubset_radius = 6\nsubset_step = 4\n'
                     'figures = false\n')
    code = main(["run", str(scene), "--output", str(tmp_path / "o"), "--no-progress",
                 "--scheduler", "tcp://127.0.0.1:9"])
    err = capsys.readouterr().err
    assert code == 1 and "cannot reach the Dask scheduler" in err
    assert "Traceback" not in err and "resume=True" not in err
    assert read_manifest(tmp_path / "o")["status"] == "failed"
