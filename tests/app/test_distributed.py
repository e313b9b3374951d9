"""Frame-pair DIC and sweeps over Dask give the numbers of the serial run."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest
import xarray as xr
from conftest import storage_tolerance

from pde_granular.app.client import get_client
from pde_granular.app.distributed import DIC_FILE, correlate_sequence
from pde_granular.app.results import open_results
from pde_granular.io.derived import open_stored
from pde_granular.app.sweep import SWEEP_FILE, sweep
from pde_granular.io.checkpoint import ResumeError, read_manifest
from pde_granular.io.schema import PRESSURE_ROUNDING

SHAPE = (64, 64)
DIC = {"subset_radius": 10, "step": 4}


def film(n: int, seed: int = 3) -> np.ndarray:
    """Speckles under a growing stretch along x plus a drift, ``n`` frames."""
    from pde_granular.virtual import render_speckles, speckle_pattern

    pattern = speckle_pattern(SHAPE, seed=seed)
    return np.stack([
        render_speckles(pattern, SHAPE,
                        displacement=lambda x, y, k=k: (0.03 * k * (1 + 0.01 * x), -0.02 * k))
        for k in range(n)
    ])


@pytest.fixture(scope="module")
def client():
    distributed = pytest.importorskip("distributed")
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                       dashboard_address=":0")
    c = distributed.Client(cluster)
    yield c
    c.close()
    cluster.close()


def load(path) -> xr.Dataset:
    """A stored file as its readers see it (velocities derived from the increments)."""
    with open_stored(path) as ds:
        return ds.load()


def assert_same_results(a: xr.Dataset, b: xr.Dataset) -> None:
    """Same variables, coordinates, attributes, NaN pattern and flags; floats equal to
    round-off (the compiled kernels may vectorise differently for differently aligned
    buffers in another process, which changes the last bits of a sum)."""
    assert set(a.data_vars) == set(b.data_vars)
    xr.testing.assert_identical(a.coords.to_dataset(), b.coords.to_dataset())
    assert a.attrs == b.attrs
    for name in a.data_vars:
        x, y = a[name].values, b[name].values
        assert a[name].attrs == b[name].attrs, name
        if x.dtype.kind == "f":
            np.testing.assert_array_equal(np.isnan(x), np.isnan(y), err_msg=name)
            # round-off of another process, and the file's rounding where one side is in memory
            np.testing.assert_allclose(x, y, rtol=1e-10, atol=1e-10 * np.nanmax(np.abs(x))
                                       + storage_tolerance(name), err_msg=name)
        else:
            np.testing.assert_array_equal(x, y, err_msg=name)


def test_one_block_reproduces_run_dic(tmp_path):
    from trackers.dic_tracker import run_dic

    frames = film(12)
    expected = run_dic(frames, 1e-3, progress=False, **DIC)
    path = correlate_sequence(frames, tmp_path / "job", block_size=100, **DIC)
    got = load(path)
    for name in ("u", "v", "u_total", "v_total", "vx", "correlation", "converged"):
        # the file keeps what its schema declares: equal to that rounding
        np.testing.assert_allclose(got[name].values, expected[name].values, rtol=0,
                                   atol=storage_tolerance(name) * 1.0001, err_msg=name)
    np.testing.assert_array_equal(got["time"].values, expected["time"].values)
    # and against the known motion: increment 0.03 (1 + 0.01 x) px, -0.02 px per frame
    xs_px = got["x_subset"].values / 0.7e-3 - 0.5
    u_px = got["u"].values / 0.7e-3
    np.testing.assert_allclose(np.nanmedian(u_px, axis=(0, 1)), 0.03 * (1 + 0.01 * xs_px), atol=2e-3)
    manifest = read_manifest(tmp_path / "job")
    assert manifest["status"] == "complete" and manifest["last_frame"] == 11
    assert manifest["files"][DIC_FILE]["records"] == 11


def test_200_frames_on_two_workers_equal_serial(tmp_path, client):
    frames = film(200)
    serial = load(correlate_sequence(frames, tmp_path / "serial", block_size=15, **DIC))
    dist = load(correlate_sequence(frames, tmp_path / "dask", block_size=15, scheduler=client, **DIC))
    assert serial.sizes["time"] == 199
    assert_same_results(serial, dist)
    assert np.isfinite(serial["u"].values).mean() > 0.9
    # cold starts at block boundaries agree with warm starts to well below the tolerance
    from trackers.dic_tracker import run_dic

    chained = run_dic(frames[:40], 1e-3, progress=False, **DIC)
    diff = np.abs(serial["u"].values[:39] - chained["u"].values) / 0.7e-3
    assert np.nanmax(diff) < 1e-3


def test_folder_source_on_workers_and_resume(tmp_path, client):
    import tifffile

    frames = (film(9) * 40000).astype(np.uint16)
    folder = tmp_path / "film"
    folder.mkdir()
    for k, f in enumerate(frames):
        tifffile.imwrite(folder / f"img_{k}.tif", f)
    full = load(correlate_sequence(folder, tmp_path / "full", block_size=3, **DIC))
    # a job stopped after the first block (as by a crash) continues where it stopped
    job = tmp_path / "job"
    with pytest.raises(KeyboardInterrupt):
        correlate_sequence(folder, job, block_size=3, roi=StopAt(4), **DIC)
    assert read_manifest(job)["status"] == "failed" and read_manifest(job)["last_frame"] == 3
    with xr.open_dataset(job / DIC_FILE) as partial:
        assert partial.sizes["time"] == 3
    with pytest.raises(ResumeError, match=r"differences: roi\)"):
        correlate_sequence(folder, job, block_size=3, resume=True, **DIC)  # another ROI
    path = correlate_sequence(folder, job, block_size=3, scheduler=client, resume=True,
                              roi=StopAt(99), **DIC)
    assert_same_results(load(path), full)
    assert read_manifest(job)["resumed"][0]["after_frame"] == 3
    # resuming a finished job changes nothing; starting over on an unfinished one is refused
    mtime = path.stat().st_mtime_ns
    assert correlate_sequence(folder, job, block_size=3, resume=True, roi=StopAt(99), **DIC) == path
    assert path.stat().st_mtime_ns == mtime
    with pytest.raises(ResumeError, match="finished DIC job with other parameters"):
        correlate_sequence(folder, job, block_size=4, resume=True, **DIC)
    manifest = read_manifest(job)
    manifest["status"] = "running"  # as a killed job leaves it
    (job / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ResumeError, match="did not finish .*resume it or choose another"):
        correlate_sequence(folder, job, block_size=3, **DIC)


class StopAt:
    """An ROI callable that interrupts the job when frame ``k`` becomes the reference."""

    def __init__(self, k):
        self.k = k

    def __call__(self, k):
        if k == self.k:
            raise KeyboardInterrupt
        return None


def test_open_results_lazy_and_cut_to_committed(tmp_path):
    pytest.importorskip("dask")
    path = correlate_sequence(film(6), tmp_path / "job", block_size=2, **DIC)
    ds = open_results(tmp_path / "job", chunks={"time": 2})
    assert type(ds["u"].data).__module__.startswith("dask")
    assert ds.attrs["run_status"] == "complete"
    loaded = ds.load()
    del loaded.attrs["run_status"]
    xr.testing.assert_identical(loaded, load(path))
    # pretend the job is still running with 3 committed records
    manifest = json.loads((tmp_path / "job" / "manifest.json").read_text())
    manifest["status"] = "running"
    (tmp_path / "job" / "manifest.json").write_text(json.dumps(manifest))
    import pde_granular.io.checkpoint as ck

    cp = ck.load_checkpoint(tmp_path / "job")
    ck.write_npz_atomic(tmp_path / "job" / "checkpoint.npz", state=cp.state, t=cp.t, frame=3,
                        porosity=np.nan, diffusivity=np.nan, records_names=np.array([DIC_FILE]),
                        records_counts=np.array([3]), format_version=1)
    part = open_results(tmp_path / "job")
    assert part.sizes["time"] == 3 and part.attrs["run_status"] == "running"


def tiny_run(scene_path, overrides, output):
    """A stand-in sweep member: writes p_in into a one-record file, fails for p_in < 0."""
    from pathlib import Path

    from pde_granular.io.netcdf import FrameWriter, VariableSpec

    if overrides["injection__p_in"] < 0:
        raise ValueError("p_in must be positive")
    Path(output).mkdir(parents=True, exist_ok=True)
    with FrameWriter(Path(output) / "results.nc", {"x": (np.arange(2.0), "m", "x")},
                     {"pressure": VariableSpec(("time", "x"), "Pa", "p")}) as w:
        w.append(0.0, pressure=np.full(2, overrides["injection__p_in"] * overrides["time__n_frames"]))
    return Path(output) / "results.nc"


def test_sweep_bookkeeping_serial(tmp_path):
    params = {"injection__p_in": [1.0, -1.0, 3.0], "time__n_frames": [1, 2]}
    runs = sweep(None, params, tmp_path / "s", run=tiny_run)
    assert [r.status for r in runs] == ["complete"] * 2 + ["failed"] * 2 + ["complete"] * 2
    assert runs[2].error == "ValueError: p_in must be positive"
    assert runs[5].overrides == {"injection__p_in": 3.0, "time__n_frames": 2}
    record = json.loads((tmp_path / "s" / SWEEP_FILE).read_text())
    assert [r["status"] for r in record["runs"]] == [r.status for r in runs]
    ds = open_results(tmp_path / "s")
    np.testing.assert_array_equal(ds["injection__p_in"].values, [1, 1, 3, 3])
    np.testing.assert_array_equal(ds["pressure"].values[:, 0, 0], [1, 2, 3, 6])
    # a second call reruns only the failed members
    (tmp_path / "s" / "run_000" / "results.nc").unlink()
    again = sweep(None, params, tmp_path / "s", run=tiny_run)
    assert not (tmp_path / "s" / "run_000" / "results.nc").exists()
    assert [r.status for r in again] == [r.status for r in runs]
    with pytest.raises(ValueError, match="holds a sweep of other parameters"):
        sweep(None, {"injection__p_in": [2.0]}, tmp_path / "s", run=tiny_run)
    with pytest.raises(ValueError, match="must be written 'table__key'"):
        sweep(None, {"p_in": [1.0]}, tmp_path / "t", run=tiny_run)
    with pytest.raises(ValueError, match="needs a non-empty list of values"):
        sweep(None, {"injection__p_in": []}, tmp_path / "t", run=tiny_run)


def test_sweep_of_real_runs_on_workers_is_linear_in_p_in(tmp_path, client):
    """The linearised equation: P / p_in is the same field for every p_in."""
    params = {"injection__p_in": [5e4, 2e5]}
    scene = tmp_path / "scene.toml"
    scene.write_text('[time]\nn_frames = 4\n[cell]\nlength = 0.1\nwidth = 0.04\n'
                     '[frames]\nsource = "synthetic"\n'
                     '[analyses]\nlaplace = false\nprofiles = false\nfigures = false\n')
    runs = sweep(scene, params, tmp_path / "s", scheduler=client)
    assert [r.status for r in runs] == ["complete", "complete"], [r.error for r in runs]
    ds = open_results(tmp_path / "s")
    ratio = ds["pressure"] / ds["injection__p_in"]
    # each run stores its pressure rounded within PRESSURE_ROUNDING p_in
    np.testing.assert_allclose(ratio.isel(run=0), ratio.isel(run=1), rtol=0,
                               atol=2 * PRESSURE_ROUNDING)
    assert float(ds["pressure"].isel(run=1).max()) == pytest.approx(2e5)


def test_without_dask(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import fails as if absent
    with pytest.raises(ImportError, match="dask.distributed is not installed.*scheduler=None"):
        with get_client("local"):
            pass
    with pytest.raises(ImportError, match="not installed"):
        correlate_sequence(film(3), tmp_path / "a", scheduler="local", **DIC)
    # the serial path needs no Dask
    path = correlate_sequence(film(3), tmp_path / "b", **DIC)
    assert load(path).sizes["time"] == 2


def test_argument_errors(tmp_path):
    with pytest.raises(TypeError, match="`scheduler` must be None, 'local'"):
        with get_client(4):
            pass
    with pytest.raises(ValueError, match="`block_size` must be a whole number"):
        correlate_sequence(film(3), tmp_path / "a", block_size=0, **DIC)
    with pytest.raises(ValueError, match="at least two frames"):
        correlate_sequence(film(1), tmp_path / "a", **DIC)
    with pytest.raises(FileNotFoundError, match="results directory .* does not exist"):
        open_results(tmp_path / "nothing")
