"""Bad input and bad luck: each case ends in a clear error or a flagged record, and
nothing written before is lost.

Cases: truncated and corrupt TIFF files, a frame missing in the middle, frames out of
order by name, 8/12/16-bit and float images, a channel detached from the inlet, an
empty region of interest, NaN and Inf, a full disk, an unwritable output directory,
and SIGINT in the middle of a run.
"""

from __future__ import annotations

import errno
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from pde_granular.app.distributed import DIC_FILE, FrameError, correlate_sequence
from pde_granular.io.checkpoint import read_manifest, start_run
from pde_granular.io.netcdf import FrameWriter, VariableSpec

SHAPE = (48, 48)
DIC = {"subset_radius": 8, "step": 6}
TESTS = Path(__file__).resolve().parents[1] / "io"  # where test_resume.py lives
# pressure only, from synthetic channel masks, no figures: the cheapest real run
SMALL_SCENE = """
[cell]
length = 0.1
width = 0.04
[time]
n_frames = 6
[frames]
source = "synthetic"
[analyses]
laplace = false
profiles = false
figures = false
"""


def film(n: int, *, bit_depth: int | None = None, shift: float = 0.25) -> np.ndarray:
    from pde_granular.virtual import render_speckles, speckle_pattern

    pattern = speckle_pattern(SHAPE, seed=11)
    return np.stack([render_speckles(pattern, SHAPE, displacement=(shift * k, 0.0),
                                     bit_depth=bit_depth) for k in range(n)])


def write_folder(folder: Path, frames: np.ndarray, names=None) -> Path:
    import tifffile

    folder.mkdir(parents=True, exist_ok=True)
    for k, f in enumerate(frames):
        tifffile.imwrite(folder / (names[k] if names else f"frame_{k:03d}.tif"), f)
    return folder


def load(path) -> xr.Dataset:
    with xr.open_dataset(path) as ds:
        return ds.load()


# -- damaged files ---------------------------------------------------------------------


def test_truncated_tiff_mid_film_stops_with_named_frame_and_resumes(tmp_path):
    frames = film(7, bit_depth=16)
    folder = write_folder(tmp_path / "film", frames)
    full = load(correlate_sequence(write_folder(tmp_path / "good", frames), tmp_path / "ref",
                                   block_size=2, **DIC))
    bad = folder / "frame_004.tif"
    intact = bad.read_bytes()
    bad.write_bytes(intact[: len(intact) // 2])
    job = tmp_path / "job"
    with pytest.raises(FrameError, match=r"frame 4 \(frame_004.tif\) of .*film cannot be used"):
        correlate_sequence(folder, job, block_size=2, **DIC)
    manifest = read_manifest(job)
    assert manifest["status"] == "failed" and "frame_004.tif" in manifest["error"]
    # pairs 0→1, 1→2 (block 0) and 2→3 of block 1 ... block 1 needs frame 4: not written
    partial = load(job / DIC_FILE)
    assert partial.sizes["time"] == 2
    xr.testing.assert_identical(partial, full.isel(time=slice(0, 2)))
    bad.write_bytes(intact)  # the frame is restored from the camera's copy
    done = load(correlate_sequence(folder, job, block_size=2, resume=True, **DIC))
    xr.testing.assert_identical(done, full)


def test_corrupt_tiff_is_refused_before_any_work(tmp_path):
    folder = write_folder(tmp_path / "film", film(4, bit_depth=8))
    (folder / "frame_002.tif").write_bytes(b"not an image at all" * 20)
    with pytest.raises(FrameError, match=r"cannot open the film .*film: TiffFileError: not a TIFF"):
        correlate_sequence(folder, tmp_path / "job", **DIC)
    assert not (tmp_path / "job" / DIC_FILE).exists()


def test_frame_source_names_a_truncated_file(tmp_path):
    from trackers.frames import FrameSource

    folder = write_folder(tmp_path / "film", film(4, bit_depth=16))
    data = (folder / "frame_002.tif").read_bytes()
    (folder / "frame_002.tif").write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match=r"failed to read .* \(file .*frame_002.tif\)"):
        FrameSource(folder)[2]


def test_frame_source_names_a_corrupt_file(tmp_path):
    from trackers.frames import FrameSource

    folder = write_folder(tmp_path / "film", film(4, bit_depth=8))
    (folder / "frame_002.tif").write_bytes(b"garbage" * 50)
    with pytest.raises(Exception, match=r"not a TIFF file.*\(file .*frame_002.tif\)"):
        FrameSource(folder)


def test_missing_frame_in_the_middle(tmp_path):
    folder = write_folder(tmp_path / "film", film(5, bit_depth=8))
    (folder / "frame_002.tif").unlink()
    with pytest.raises(FrameError, match=r"frames are missing in .*film.*number 1 is followed by 3"):
        correlate_sequence(folder, tmp_path / "job", **DIC)
    assert not (tmp_path / "job" / DIC_FILE).exists()


def test_frames_out_of_order_by_name_are_read_by_number(tmp_path):
    from trackers.frames import FrameSource

    frames = film(12, bit_depth=16)
    names = [f"shot{k}.tif" for k in range(12)]  # shot10 sorts before shot2 as text
    order = np.random.default_rng(0).permutation(12)
    folder = tmp_path / "film"
    for k in order:  # written in random order, too
        write_folder(folder, frames[k : k + 1], [names[k]])
    source = FrameSource(folder)
    for k in range(12):
        np.testing.assert_array_equal(source[k], frames[k].astype(float))
    by_name = load(correlate_sequence(folder, tmp_path / "a", block_size=4, **DIC))
    in_memory = load(correlate_sequence(frames, tmp_path / "b", block_size=4, **DIC))
    np.testing.assert_array_equal(by_name["u"].values, in_memory["u"].values)


@pytest.mark.parametrize("bit_depth", [8, 12, 16, None])
def test_bit_depths_and_float_frames_measure_the_same_motion(tmp_path, bit_depth):
    frames = film(3, bit_depth=bit_depth)
    if bit_depth is None:
        frames = frames.astype(np.float32)
    ds = load(correlate_sequence(frames, tmp_path / "job", bit_depth=bit_depth, **DIC))
    u_px = ds["u"].values / 0.7e-3
    assert np.isfinite(u_px).mean() > 0.9
    tolerance = 0.03 if bit_depth == 8 else 0.01  # quantisation noise of 8-bit frames
    np.testing.assert_allclose(np.nanmedian(u_px, axis=(1, 2)), [0.25, 0.25], atol=tolerance)


def test_twelve_bit_overflow_and_unsupported_types(tmp_path):
    frames = film(3, bit_depth=16)
    with pytest.raises(FrameError, match="frame 0 of the film cannot be used: ValueError: frame 0 "
                                         "has values up to .* more than a 12-bit camera records"):
        correlate_sequence(frames, tmp_path / "a", bit_depth=12, **DIC)
    with pytest.raises(FrameError, match="unsupported pixel type int32"):
        correlate_sequence(frames.astype(np.int32), tmp_path / "b", **DIC)


# -- masks and regions -----------------------------------------------------------------


def test_channel_detached_from_the_inlet(tmp_path):
    from pde_granular.geometry import HeleShawCell
    from trackers.channel_mask import masks_on_grid
    from trackers.segmentation import segment_channel

    initial = np.full((40, 60), 200.0)
    frame = initial.copy()
    frame[18:22, 0:15] = 20.0  # a channel from the inlet (column 0)
    frame[5:9, 40:46] = 20.0  # a dark pocket far from it (e.g. a tracer cluster)
    everything = segment_channel(frame, initial)
    attached = segment_channel(frame, initial, inlet_connected=True)
    assert everything[5:9, 40:46].all() and not attached[5:9, 40:46].any()
    assert attached[18:22, 0:15].all()
    cell = HeleShawCell(length=60 * 0.7e-3, width=40 * 0.7e-3, spacing=2.8e-3, pixel_size=0.7e-3)
    grid = masks_on_grid([attached], cell, source="mask_images")[0]
    assert grid.shape == cell.shape and grid.any()
    ix, iy = np.nonzero(grid)
    assert ix.min() == 0 and ix.max() < 5  # only the attached channel reaches the grid


def test_empty_roi_is_recorded_as_flagged_frames(tmp_path):
    frames = film(4)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        ds = load(correlate_sequence(frames, tmp_path / "job", roi=np.zeros(SHAPE, bool), **DIC))
    assert ds.sizes["time"] == 3
    assert np.isnan(ds["u"].values).all() and (ds["converged"].values == 0).all()
    assert read_manifest(tmp_path / "job")["status"] == "complete"
    from trackers.dic import correlate

    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        res = correlate(frames[0], frames[1], roi=np.zeros(SHAPE, bool), **DIC)
    meanings = res["flag"].attrs["flag_meanings"].split()
    assert {meanings[int(f)] for f in np.unique(res["flag"].values)} == {"outside_roi"}


def test_empty_roi_warning_names_the_roi():
    from trackers.dic import correlate

    frames = film(2)
    with pytest.warns(RuntimeWarning, match="(?i)roi .*empty|empty .*roi|no pixel"):
        correlate(frames[0], frames[1], roi=np.zeros(SHAPE, bool), **DIC)


# -- NaN and Inf -----------------------------------------------------------------------


def test_nan_in_a_frame_stops_the_job_after_the_good_pairs(tmp_path):
    frames = film(8).astype(np.float32)
    frames[5, 10, 10] = np.nan
    frames[5, 11, 11] = np.inf
    job = tmp_path / "job"
    with pytest.raises(FrameError, match="frame 5 of the film cannot be used: ValueError: frame 5 "
                                         "contains 2 NaN or infinite pixels"):
        correlate_sequence(frames, job, block_size=2, **DIC)
    partial = load(job / DIC_FILE)
    assert partial.sizes["time"] == 4  # blocks (0-2), (2-4) done; (4-6) needs frame 5
    clean = load(correlate_sequence(film(8).astype(np.float32)[:5], tmp_path / "clean",
                                    block_size=2, **DIC))
    np.testing.assert_array_equal(partial["u"].values, clean["u"].values)


def test_nan_and_inf_reach_no_computation():
    from trackers.dic import correlate
    from trackers.segmentation import segment_channel

    a = film(2)[0]
    b = a.copy()
    b[3, 3] = np.inf
    with pytest.raises(ValueError, match="`deformed` contains 1 NaN or infinite pixels"):
        correlate(a, b, **DIC)
    b[3, 3] = np.nan
    with pytest.raises(ValueError, match="`frame` contains 1 NaN or infinite pixels"):
        segment_channel(b, a)


# -- full disk, unwritable output --------------------------------------------------------


def _drive():
    """The small checkpointed driver of test_resume.py."""
    sys.path.insert(0, str(TESTS))
    try:
        import test_resume
    finally:
        sys.path.remove(str(TESTS))
    return test_resume


def test_disk_full_mid_run_keeps_committed_frames_and_resumes(tmp_path, monkeypatch):
    driver = _drive()
    ref = tmp_path / "ref"
    driver.drive(ref)
    out = tmp_path / "run"
    original = FrameWriter._write_record
    calls = {"n": 0}

    def disk_full_on_9th(self, k, t, data):
        calls["n"] += 1
        if calls["n"] == 9:
            raise OSError(errno.ENOSPC, "No space left on device")
        return original(self, k, t, data)

    monkeypatch.setattr(FrameWriter, "_write_record", disk_full_on_9th)
    with pytest.raises(OSError, match="could not append frame .* No space left on device") as err:
        driver.drive(out)
    assert err.value.errno == errno.ENOSPC
    monkeypatch.undo()
    manifest = read_manifest(out)
    assert manifest["status"] == "failed" and "No space left" in manifest["error"]
    # appends 1..8 went through (frames 0-4 and the results record of frame 5); the
    # 9th, the profile of frame 5, failed, so frame 5 was never committed
    assert manifest["last_frame"] == 4
    with xr.open_dataset(out / "results.nc") as part, xr.open_dataset(ref / "results.nc") as full:
        assert part.sizes["time"] == 6
        xr.testing.assert_identical(part.isel(time=slice(0, 5)), full.isel(time=slice(0, 5)))
    driver.drive(out, resume=True)  # space was freed
    driver.assert_same_files(out, ref)


def test_disk_full_in_the_pipeline_keeps_earlier_frames(tmp_path, monkeypatch):
    from pde_granular.app.pipeline import run_scene
    from pde_granular.app.scenes import load_scene

    original = FrameWriter._write_record
    calls = {"n": 0}

    def disk_full_on_4th(self, k, t, data):
        if self.path.name == "results.nc":
            calls["n"] += 1
            if calls["n"] == 4:
                raise OSError(errno.ENOSPC, "No space left on device")
        return original(self, k, t, data)

    monkeypatch.setattr(FrameWriter, "_write_record", disk_full_on_4th)
    path = tmp_path / "scene.toml"
    path.write_text(SMALL_SCENE)
    scene = load_scene(path)
    with pytest.raises(OSError, match=r"could not append frame 3 .*results.nc: No space left.*"
                                      r"the 3 frame\(s\) written before are intact"):
        run_scene(scene, tmp_path / "out", progress=False)
    with xr.open_dataset(tmp_path / "out" / "results.nc") as ds:
        assert ds.sizes["time"] == 3
        p = ds["pressure"].values
        assert np.isfinite(p).all() and p.max() <= scene["injection"]["p_in"] * (1 + 1e-12)


def test_unwritable_output(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    with pytest.raises(OSError, match="cannot create the output directory .*a_file/run"):
        start_run(blocker / "run", {"scene": {}})
    with pytest.raises(OSError, match="cannot create the output file .*a_file/x.nc.*writable"):
        FrameWriter(blocker / "x.nc", {"x": (np.arange(2.0), "m", "x")},
                    {"p": VariableSpec(("time", "x"), "Pa", "p")})


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0,
                    reason="root ignores directory permissions")
def test_read_only_directory(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        with pytest.raises(OSError, match="cannot create the output file .*ro/x.nc"):
            FrameWriter(ro / "x.nc", {"x": (np.arange(2.0), "m", "x")},
                        {"p": VariableSpec(("time", "x"), "Pa", "p")})
    finally:
        ro.chmod(0o700)


# -- SIGINT ------------------------------------------------------------------------------


def test_sigint_mid_run_marks_the_run_failed_and_it_resumes(tmp_path):
    driver = _drive()
    ref = tmp_path / "ref"
    driver.drive(ref)
    out = tmp_path / "run"
    proc = driver.run_driver(out, "--delay", "0.02")
    seen = -1
    while seen < 8:
        line = proc.stdout.readline()
        assert line, proc.stderr.read()
        seen = int(line)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode != 0 and "KeyboardInterrupt" in stderr
    manifest = read_manifest(out)
    assert manifest["status"] == "failed" and manifest["error"].startswith("KeyboardInterrupt")
    n = manifest["last_frame"] + 1
    assert n >= 9
    with xr.open_dataset(out / "results.nc") as part, xr.open_dataset(ref / "results.nc") as full:
        xr.testing.assert_identical(part.isel(time=slice(0, n)), full.isel(time=slice(0, n)))
    driver.drive(out, resume=True)
    driver.assert_same_files(out, ref)


def test_sigint_to_the_command_line_leaves_a_readable_file(tmp_path):
    out = tmp_path / "out"
    scene = tmp_path / "scene.toml"
    scene.write_text(SMALL_SCENE.replace("n_frames = 6", "n_frames = 400")
                     .replace("length = 0.1", "length = 0.2"))
    proc = subprocess.Popen([sys.executable, "-m", "pde_granular.app.cli", "run", str(scene),
                             "--output", str(out), "--no-progress"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    n = 0
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            with xr.open_dataset(out / "results.nc") as ds:
                n = ds.sizes["time"]
        except (OSError, ValueError, KeyError):
            n = 0
        if n >= 3:
            break
        time.sleep(0.05)
    if proc.poll() is not None:
        pytest.skip("the run ended before it could be interrupted")
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode != 0
    with xr.open_dataset(out / "results.nc") as ds:
        assert ds.sizes["time"] >= n
        p = ds["pressure"].values
        assert np.isfinite(p[:n]).all() and ds["pressure"].attrs["units"] == "Pa"
