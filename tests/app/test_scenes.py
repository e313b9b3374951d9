"""Scene validation and the main job on a small scene."""

import json

import numpy as np
import pytest
import xarray as xr

from pde_granular.app.cli import main
from pde_granular.app.scenes import SceneError, default_scene_path, load_scene


def _write(tmp_path, text, name="scene.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


SMALL = """
[scene]
name = "small"
[cell]
length = 0.06
width = 0.024
spacing = 0.002
[injection]
p_in = 50e3
[time]
n_frames = 13
[analyses]
laplace = true
store_every = 3
"""


def test_default_scene_is_valid():
    scene = load_scene()
    assert scene.name == "default"
    assert default_scene_path().is_file()
    assert scene["injection"]["p_in"] == 200e3
    assert scene["frames"]["source"] == "virtual"


def test_unknown_keys_and_bad_values_are_reported_together(tmp_path):
    path = _write(tmp_path, """
[cell]
lenght = 0.7
[injection]
p_in = -5
[time]
n_frames = 0
[colour]
x = 1
""")
    with pytest.raises(SceneError) as err:
        load_scene(path)
    message = str(err.value)
    for fragment in ("unknown key `lenght`", "p_in must be a positive", "n_frames", "unknown table [colour]"):
        assert fragment in message


def test_missing_masks_folder(tmp_path):
    path = _write(tmp_path, '[frames]\nsource = "masks"\npath = "nowhere"\n')
    with pytest.raises(SceneError, match="does not exist"):
        load_scene(path)


def test_run_small_scene_writes_results(tmp_path):
    path = _write(tmp_path, SMALL)
    out = tmp_path / "out"
    assert main(["run", str(path), "--output", str(out), "--no-progress"]) == 0
    with xr.open_dataset(out / "results.nc") as ds:
        assert ds.sizes["time"] == 5  # t = 0, 3, 6, 9, 12 ms
        np.testing.assert_allclose(ds["time"], np.arange(0, 13, 3) * 1e-3)
        p = ds["pressure"].values
        assert np.all(p >= -1e-9) and np.all(p <= 50e3 * (1 + 1e-12))
        components = json.loads(ds.attrs["components"])
        assert components["laplace"] and not components["advection"] and not components["dic"]
        assert "laplace_pressure" in ds
        for name in ds.data_vars:
            assert ds[name].attrs["units"]
    summary = (out / "summary.md").read_text()
    assert "left out" in summary and "included" in summary
    assert any(p.suffix == ".png" for p in out.iterdir())


def test_scene_without_laplace_does_not_store_it(tmp_path):
    path = _write(tmp_path, SMALL.replace("laplace = true", "laplace = false"))
    out = tmp_path / "out"
    assert main(["run", str(path), "--output", str(out), "--no-progress", "--frames", "3"]) == 0
    with xr.open_dataset(out / "results.nc") as ds:
        assert "laplace_pressure" not in ds
        assert not json.loads(ds.attrs["components"])["laplace"]


def test_cli_reports_bad_scene(tmp_path, capsys):
    path = _write(tmp_path, "[injection]\np_in = 0\n")
    assert main(["run", str(path), "--output", str(tmp_path / "o")]) == 2
    assert "p_in" in capsys.readouterr().err


def _write_frames(folder, shapes):
    import tifffile

    folder.mkdir()
    for k, shape in enumerate(shapes):
        tifffile.imwrite(folder / f"frame_{k:03d}.tif", np.full(shape, 100, np.uint8))


def test_frames_of_different_sizes_are_reported_before_work(tmp_path):
    _write_frames(tmp_path / "film", [(20, 40), (20, 40), (21, 40)])
    path = _write(tmp_path, '[frames]\nsource = "images"\npath = "film"\n[time]\nn_frames = 3\n')
    with pytest.raises(SceneError, match="frame"):
        load_scene(path)


def test_time_span_beyond_the_frames_is_reported_before_work(tmp_path):
    _write_frames(tmp_path / "film", [(20, 40)] * 3)
    path = _write(tmp_path, '[frames]\nsource = "images"\npath = "film"\n[time]\nn_frames = 10\n')
    with pytest.raises(SceneError, match="exceeds the 3"):
        load_scene(path)
