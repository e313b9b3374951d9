"""Kill a run, resume it, and get the file of an uninterrupted run.

The run is a small driver (this file run as a script) that follows the commit order
the pipeline uses: append every record of a frame (flushed), then
:func:`commit_frame`; :func:`finish_run` at the end; on ``--resume``
:func:`resume_point` and :func:`reopen_writers`. Its physics is an explicit
diffusion on a 40 × 20 grid with a growing channel held at ``p_in``, cheap enough to
run many times and deterministic to the last bit.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

NX, NY, N_FRAMES = 40, 20, 30
P_IN, FRAME = 5e4, 1e-3
SCENE = {"cell": {"nx": NX, "ny": NY}, "injection": {"p_in": P_IN},
         "time": {"n_frames": N_FRAMES, "frame_interval": FRAME}}


def channel(k: int) -> np.ndarray:
    mask = np.zeros((NX, NY), dtype=bool)
    mask[: k // 2 + 1, NY // 2 - 1 : NY // 2 + 1] = True
    return mask


def advance(p: np.ndarray, mask: np.ndarray, n_steps: int = 20) -> np.ndarray:
    """Explicit diffusion steps (r = 0.2): inlet x=0 at p_in, outlet at 0, sealed sides."""
    for _ in range(n_steps):
        q = np.pad(p, 1, mode="edge")
        q[0, :], q[-1, :] = 2 * P_IN - p[0, :].mean(), -p[-1, :].mean()
        p = p + 0.2 * (q[2:, 1:-1] + q[:-2, 1:-1] + q[1:-1, 2:] + q[1:-1, :-2] - 4 * p)
        p[mask] = P_IN
    return p


def drive(output: Path, *, resume: bool = False, delay: float = 0.0,
          die_after_append: int | None = None) -> None:
    from pde_granular.io.checkpoint import (
        commit_frame, finish_run, read_manifest, reopen_writers, resume_point, start_run)
    from pde_granular.io.netcdf import FrameWriter, VariableSpec

    if resume:
        point = resume_point(output, scene=SCENE)
        writers = reopen_writers(output, point)
        p, first = point.state.copy(), point.frame + 1
    else:
        start_run(output, SCENE, files=["results.nc", "profiles.nc"], n_frames=N_FRAMES)
        coords = {"x": (np.arange(NX) * 2e-3, "m", "distance from the inlet"),
                  "y": (np.arange(NY) * 2e-3, "m", "distance across the cell")}
        writers = {
            "results.nc": FrameWriter(output / "results.nc", coords, {
                "pressure": VariableSpec(("time", "x", "y"), "Pa", "pore overpressure"),
                "channel_mask": VariableSpec(("time", "x", "y"), "1", "air channel", "i1"),
                "porosity": VariableSpec(("time",), "1", "porosity"),
            }, {"p_in": P_IN}),
            # a second file stored every other frame: its record count differs
            "profiles.nc": FrameWriter(output / "profiles.nc", {"x": coords["x"]}, {
                "mean_pressure": VariableSpec(("time", "x"), "Pa", "width-averaged pressure"),
            }),
        }
        p, first = np.zeros((NX, NY)), 0
    manifest = read_manifest(output)
    try:
        for k in range(first, N_FRAMES):
            mask = channel(k)
            p = advance(p, mask)
            t = (k + 1) * FRAME
            porosity = 0.56 + 1e-3 * mask.sum()
            writers["results.nc"].append(t, pressure=p, channel_mask=mask.astype(np.int8),
                                         porosity=porosity)
            if k % 2 == 1:
                writers["profiles.nc"].append(t, mean_pressure=p.mean(axis=1))
            if k == die_after_append:
                os.kill(os.getpid(), signal.SIGKILL)
            manifest = commit_frame(output, k, t, p, porosity=porosity, diffusivity=0.3,
                                    records=writers, manifest=manifest)
            print(k, flush=True)
            time.sleep(delay)
    except BaseException as err:
        for w in writers.values():
            w.close()
        finish_run(output, "failed", error=err)
        raise
    for w in writers.values():
        w.close()
    finish_run(output, "complete")


def run_driver(output: Path, *args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, __file__, str(output), *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def assert_same_files(a: Path, b: Path) -> None:
    import xarray as xr

    for name in ("results.nc", "profiles.nc"):
        with xr.open_dataset(a / name) as da, xr.open_dataset(b / name) as db:
            xr.testing.assert_identical(da, db)


def reference(tmp_path: Path) -> Path:
    out = tmp_path / "uninterrupted"
    drive(out)
    return out


def test_sigkill_at_random_moments_then_resume(tmp_path):
    import xarray as xr

    from pde_granular.io.checkpoint import read_manifest

    ref = reference(tmp_path)
    rng = np.random.default_rng(7)
    for trial in range(2):
        out = tmp_path / f"killed_{trial}"
        proc = run_driver(out, "--delay", "0.01")
        # let a random number of frames commit, then kill whatever the driver is doing
        target = int(rng.integers(3, N_FRAMES - 5))
        seen = -1
        while seen < target:
            line = proc.stdout.readline()
            assert line, proc.stderr.read()
            seen = int(line)
        time.sleep(float(rng.uniform(0, 0.01)))
        proc.send_signal(signal.SIGKILL)
        proc.communicate()  # waits and closes the pipes
        assert read_manifest(out)["status"] == "running"  # killed: nobody marked it
        with xr.open_dataset(out / "results.nc") as partial:  # readable before resuming
            assert partial.sizes["time"] >= seen + 1
            assert partial["pressure"].attrs["units"] == "Pa"
        drive(out, resume=True)
        assert_same_files(out, ref)
        manifest = read_manifest(out)
        assert manifest["status"] == "complete" and manifest["last_frame"] == N_FRAMES - 1
        assert manifest["files"]["profiles.nc"]["records"] == N_FRAMES // 2


def test_sigkill_between_append_and_commit(tmp_path):
    """Frame 11 is in the file but not in the checkpoint: it is computed and written again."""
    import xarray as xr

    from pde_granular.io.checkpoint import load_checkpoint

    ref = reference(tmp_path)
    out = tmp_path / "killed"
    proc = run_driver(out, "--die-after-append", "11")
    proc.communicate()  # waits and closes the pipes
    assert proc.returncode == -signal.SIGKILL
    assert load_checkpoint(out).frame == 10
    with xr.open_dataset(out / "results.nc") as partial:
        assert partial.sizes["time"] == 12  # one record beyond the checkpoint
    with xr.open_dataset(out / "profiles.nc") as partial:
        assert partial.sizes["time"] == 6  # frame 11 wrote a profile record too
    drive(out, resume=True)
    assert_same_files(out, ref)


if __name__ == "__main__":
    import argparse
    import types

    # the driver needs only pde_granular.io; registering the package without running
    # its __init__ spares every killed process the import of py-pde and numba
    package = types.ModuleType("pde_granular")
    package.__path__ = [str(Path(__file__).resolve().parents[2] / "pde_granular")]
    sys.modules.setdefault("pde_granular", package)

    # a job started in the background of a non-interactive shell (as a CI script may
    # start the test suite) inherits SIGINT ignored, and Python then installs no
    # KeyboardInterrupt handler: the interrupt tests need the default one
    import signal

    signal.signal(signal.SIGINT, signal.default_int_handler)

    parser = argparse.ArgumentParser()
    parser.add_argument("output", type=Path)
    parser.add_argument("--resume", action="store_true")
    parser.add_argument("--delay", type=float, default=0.0)
    parser.add_argument("--die-after-append", type=int, default=None)
    args = parser.parse_args()
    drive(args.output, resume=args.resume, delay=args.delay,
          die_after_append=args.die_after_append)
