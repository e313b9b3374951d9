"""Kill the main job with SIGKILL, resume it from the command line, compare."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import xarray as xr

from pde_granular.app.cli import main

SCENE = """
[scene]
name = "resume-test"
[cell]
length = 0.1
width = 0.04
spacing = 0.002
[material]
update_porosity = false
[injection]
p_in = 100e3
[time]
n_frames = 150
[frames]
source = "synthetic"
advance = 0.3
[solver]
name = "euler"
[analyses]
laplace = false
profiles = true
figures = false
"""


def _run_cli(args, **kwargs):
    return subprocess.Popen([sys.executable, "-m", "pde_granular.app.cli", *args],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, **kwargs)


def _last_frame(out):
    try:
        return json.loads((out / "manifest.json").read_text()).get("last_frame", -1)
    except (FileNotFoundError, json.JSONDecodeError):
        return -1


def _kill_after_frame(scene, output, frame, timeout):
    """Start the main job, SIGKILL it once `frame` is committed; the last committed frame."""
    proc = _run_cli(["run", str(scene), "--output", str(output), "--no-progress"])
    deadline = time.time() + timeout
    while _last_frame(output) < frame and proc.poll() is None and time.time() < deadline:
        time.sleep(0.005)
    if proc.poll() is not None:
        pytest.fail(f"the run ended before it could be killed: {proc.stderr.read().decode()}")
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate()  # waits and closes the stderr pipe
    return _last_frame(output)


def test_sigkill_then_resume_equals_uninterrupted(tmp_path):
    scene = tmp_path / "scene.toml"
    scene.write_text(SCENE)
    ref, cut = tmp_path / "ref", tmp_path / "cut"
    assert main(["run", str(scene), "--output", str(ref), "--no-progress"]) == 0

    stopped_at = _kill_after_frame(scene, cut, 20, timeout=120)
    assert 20 <= stopped_at < 149
    with xr.open_dataset(cut / "results.nc") as partial:  # the partial file is readable
        assert partial.sizes["time"] >= stopped_at + 1
    assert json.loads((cut / "manifest.json").read_text())["status"] == "running"

    assert main(["run", "--resume", str(cut), "--no-progress"]) == 0
    with xr.open_dataset(ref / "results.nc") as a, xr.open_dataset(cut / "results.nc") as b:
        assert a.sizes["time"] == b.sizes["time"] == 150
        for name in ("time", "pressure", "channel_mask", "porosity", "diffusivity"):
            np.testing.assert_array_equal(a[name].values, b[name].values, err_msg=name)
    manifest = json.loads((cut / "manifest.json").read_text())
    assert manifest["status"] == "complete" and manifest["resumed"]
    with xr.open_dataset(ref / "analysis.nc") as a, xr.open_dataset(cut / "analysis.nc") as b:
        xr.testing.assert_identical(a, b)


def test_resume_refuses_a_complete_run(tmp_path, capsys):
    scene = tmp_path / "scene.toml"
    scene.write_text(SCENE.replace("n_frames = 150", "n_frames = 3"))
    assert main(["run", str(scene), "--output", str(tmp_path / "o"), "--no-progress"]) == 0
    assert main(["run", "--resume", str(tmp_path / "o")]) == 2
    assert "already complete" in capsys.readouterr().err


def test_resume_refuses_scenes_with_dic(tmp_path, capsys):
    assert main(["run", "--resume", str(tmp_path / "nothing")]) == 2
    assert "manifest" in capsys.readouterr().err


VIRTUAL_SCENE = """
[scene]
name = "resume-virtual"
[cell]
length = 0.2
width = 0.1
spacing = 0.005
pixel_size = 0.0025
[time]
n_frames = 60
[frames]
source = "virtual"
[analyses]
dic = true
strain = true
compaction = true
rheology = true
subset_radius = 8
subset_step = 3
figures = false
"""


def test_sigkill_of_a_virtual_dic_run_then_resume_equals_uninterrupted(tmp_path):
    scene = tmp_path / "scene.toml"
    scene.write_text(VIRTUAL_SCENE)
    ref, cut = tmp_path / "ref", tmp_path / "cut"
    assert main(["run", str(scene), "--output", str(ref), "--no-progress"]) == 0

    assert 10 <= _kill_after_frame(scene, cut, 10, timeout=180) < 59

    assert main(["run", "--resume", str(cut), "--no-progress"]) == 0
    # equal up to round-off: the DIC of a resumed process may sum in another order
    # (compiled loops vectorise differently for differently aligned buffers)
    for name in ("results.nc", "dic.nc", "strain.nc", "compaction.nc", "rheology.nc"):
        with xr.open_dataset(ref / name) as a, xr.open_dataset(cut / name) as b:
            assert a.sizes == b.sizes and set(a.data_vars) == set(b.data_vars), name
            np.testing.assert_array_equal(a["time"].values, b["time"].values)
            for var in a.data_vars:
                expected = a[var].values.astype(float)
                scale = np.nanmax(np.abs(expected)) if np.isfinite(expected).any() else 0.0
                np.testing.assert_allclose(b[var].values, expected, rtol=0, atol=1e-9 * scale,
                                           err_msg=f"{name}:{var}")
    assert (ref / "summary.md").read_text().split("## Components")[0].split("## Error")[1] == \
        (cut / "summary.md").read_text().split("## Components")[0].split("## Error")[1]
