"""FrameWriter: round trips, reopening after the committed record, errors, SIGKILL."""

from __future__ import annotations

import errno
import os
import random
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import xarray as xr

from pde_granular.io import netcdf as netcdf_module
from pde_granular.io.netcdf import FORMATS, FrameWriter, VariableSpec

NX, NY = 12, 5


def make_writer(path, **kw):
    return FrameWriter(
        path,
        {"x": (np.linspace(0, 1, NX), "m", "distance"), "y": (np.arange(NY) * 0.1, "m", "across")},
        {
            "pressure": VariableSpec(("time", "x", "y"), "Pa", "pore overpressure"),
            "channel_mask": VariableSpec(("time", "x", "y"), "1", "channel", "i1",
                                         {"flag_values": [0, 1], "flag_meanings": "packing channel"}),
            "porosity": VariableSpec(("time",), "1", "porosity"),
            "permeability_map": VariableSpec(("x", "y"), "m2", "static map"),
        },
        {"p_in": 1e5, "note": {"a": 1}},
        **kw,
    )


def frame(k):
    return np.full((NX, NY), float(k)) + np.arange(NX * NY).reshape(NX, NY) * 1e-3


@pytest.mark.parametrize("fmt", FORMATS)
def test_round_trip_every_format(tmp_path, fmt):
    path = tmp_path / "a.nc"
    with make_writer(path, format=fmt) as w:
        w.write_static(permeability_map=np.ones((NX, NY)))
        for k in range(3):
            assert w.append(k * 1e-3, pressure=frame(k), channel_mask=np.eye(NX, NY, dtype=np.int8),
                            porosity=0.5 + k) == k
        w.set_attrs(final=1.5)
    with xr.open_dataset(path) as ds:
        assert ds.sizes["time"] == 3
        np.testing.assert_array_equal(ds["pressure"].values[2], frame(2))
        np.testing.assert_array_equal(ds["porosity"].values, [0.5, 1.5, 2.5])
        assert ds["pressure"].attrs["units"] == "Pa" and ds["time"].attrs["units"] == "s"
        assert ds["channel_mask"].attrs["flag_meanings"] == "packing channel"
        assert ds.attrs["final"] == 1.5 and ds.attrs["note"] == "{'a': 1}"


def test_reopen_reads_schema_and_appends(tmp_path):
    path = tmp_path / "a.nc"
    with make_writer(path) as w:
        w.append(0.0, pressure=frame(0))
    w = FrameWriter(path, mode="a", attrs={"resumed": 1})
    assert w.n_frames == 1
    assert w.variables["channel_mask"].dtype == "i1"
    assert w.variables["pressure"].units == "Pa"
    assert w.append(1e-3, pressure=frame(1), porosity=0.4) == 1
    w.close()
    with xr.open_dataset(path) as ds:
        np.testing.assert_array_equal(ds["pressure"].values, [frame(0), frame(1)])
        assert np.isnan(ds["porosity"].values[0]) and ds["porosity"].values[1] == 0.4
        assert ds.attrs["resumed"] == 1 and ds.attrs["p_in"] == 1e5


def test_reopen_with_start_overwrites_uncommitted_records(tmp_path):
    path = tmp_path / "a.nc"
    with make_writer(path) as w:
        for k in range(5):
            w.append(k, pressure=frame(k))
    with FrameWriter(path, mode="a", start=3) as w:
        assert w.n_frames == 3
        w.append(3, pressure=frame(30))
        w.append(4, pressure=frame(40))
        w.append(5, pressure=frame(50))
    with xr.open_dataset(path) as ds:
        np.testing.assert_array_equal(ds["time"].values, np.arange(6.0))
        np.testing.assert_array_equal(ds["pressure"].values[:3], [frame(0), frame(1), frame(2)])
        np.testing.assert_array_equal(ds["pressure"].values[3:], [frame(30), frame(40), frame(50)])


def test_reopen_checks(tmp_path):
    path = tmp_path / "a.nc"
    with make_writer(path) as w:
        w.append(0.0, pressure=frame(0))
    with pytest.raises(ValueError, match=r"`start` must be a record count between 0 and the 1"):
        FrameWriter(path, mode="a", start=2)
    with pytest.raises(ValueError, match=r"variable `pressure` should have dims \('time', 'x'\)"):
        FrameWriter(path, mode="a", variables={"pressure": VariableSpec(("time", "x"), "Pa", "p")})
    with pytest.raises(ValueError, match="needs `coords` and `variables`"):
        FrameWriter(tmp_path / "missing.nc", mode="a")
    with pytest.raises(ValueError, match="`start` only applies to mode='a'"):
        FrameWriter(path, {}, {}, start=0)
    with pytest.raises(ValueError, match="`format` must be one of"):
        FrameWriter(tmp_path / "b.nc", {}, {}, format="HDF4")


def test_bad_records_are_refused_without_advancing(tmp_path):
    path = tmp_path / "a.nc"
    w = make_writer(path)
    w.append(0.0, pressure=frame(0))
    with pytest.raises(ValueError, match=r"`pressure` must have shape \(12, 5\).*got \(5, 12\)"):
        w.append(1e-3, pressure=frame(1).T)
    with pytest.raises(KeyError, match="unknown variables \\['pressur'\\]"):
        w.append(1e-3, pressur=frame(1))
    with pytest.raises(KeyError, match="write it with write_static"):
        w.append(1e-3, permeability_map=np.ones((NX, NY)))
    with pytest.raises(ValueError, match="`time` must be finite"):
        w.append(np.nan, pressure=frame(1))
    with pytest.raises(KeyError, match="not a static"):
        w.write_static(pressure=frame(1))
    assert w.n_frames == 1
    w.close()
    with xr.open_dataset(path) as ds:
        assert ds.sizes["time"] == 1


def test_disk_full_keeps_earlier_frames(tmp_path, monkeypatch):
    path = tmp_path / "a.nc"
    w = make_writer(path)
    calls = {"n": 0}
    original = FrameWriter._write_record

    def failing(self, k, t, data):
        calls["n"] += 1
        if calls["n"] == 3:
            raise OSError(errno.ENOSPC, "No space left on device")
        return original(self, k, t, data)

    monkeypatch.setattr(FrameWriter, "_write_record", failing)
    w.append(0.0, pressure=frame(0))
    w.append(1e-3, pressure=frame(1))
    with pytest.raises(OSError, match=r"could not append frame 2 \(t = 0.002 s\).*No space left.*"
                                      r"the 2 frame\(s\) written before are intact") as info:
        w.append(2e-3, pressure=frame(2))
    assert info.value.errno == errno.ENOSPC
    assert w.n_frames == 2
    assert w.append(2e-3, pressure=frame(2)) == 2  # space freed: the same frame again
    w.close()
    with xr.open_dataset(path) as ds:
        np.testing.assert_array_equal(ds["pressure"].values, [frame(0), frame(1), frame(2)])


def test_library_error_becomes_oserror(tmp_path, monkeypatch):
    w = make_writer(tmp_path / "a.nc")
    w.append(0.0, pressure=frame(0))

    def hdf_error(self):
        raise RuntimeError("NetCDF: HDF error")

    monkeypatch.setattr(FrameWriter, "_sync", hdf_error)  # what netCDF4 raises on a failed flush
    with pytest.raises(OSError, match="could not append frame 1 .*NetCDF: HDF error"):
        w.append(1e-3, pressure=frame(1))
    monkeypatch.undo()
    w.close()
    with pytest.raises(ValueError, match="is closed; reopen it with mode='a'"):
        w.append(1e-3, pressure=frame(1))
    with xr.open_dataset(tmp_path / "a.nc") as ds:
        np.testing.assert_array_equal(ds["pressure"].values[0], frame(0))


def test_unwritable_location(tmp_path):
    blocker = tmp_path / "not_a_dir"
    blocker.write_text("x")
    with pytest.raises(OSError, match="cannot create the output file .*not_a_dir/a.nc.*choose a writable"):
        make_writer(blocker / "a.nc")


def test_durable_writes_the_same_file(tmp_path):
    for durable in (False, True):
        with make_writer(tmp_path / f"{durable}.nc", durable=durable) as w:
            w.append(0.0, pressure=frame(0))
    with xr.open_dataset(tmp_path / "False.nc") as a, xr.open_dataset(tmp_path / "True.nc") as b:
        xr.testing.assert_identical(a, b)


# the writer module is loaded from its file alone: importing the package would compile
# numba code in every killed process
APPENDER = r"""
import importlib.util
import sys
import numpy as np
spec = importlib.util.spec_from_file_location("frame_writer", sys.argv[3])
mod = importlib.util.module_from_spec(spec)
sys.modules["frame_writer"] = mod
spec.loader.exec_module(mod)
FrameWriter, VariableSpec = mod.FrameWriter, mod.VariableSpec
path, fmt = sys.argv[1], sys.argv[2]
nx, ny = 350, 160
w = FrameWriter(path, {"x": (np.arange(nx) * 1.0, "m", "x"), "y": (np.arange(ny) * 1.0, "m", "y")},
                {"pressure": VariableSpec(("time", "x", "y"), "Pa", "p"),
                 "mask": VariableSpec(("time", "x", "y"), "1", "m", "i1")}, format=fmt)
rng = np.random.default_rng(0)
k = 0
while True:
    w.append(float(k), pressure=k + 1e-3 * rng.random((nx, ny)), mask=np.full((nx, ny), k % 2, np.int8))
    print(k, flush=True)
    k += 1
"""


def kill_and_check(tmp_path, fmt, n_kills, seed=0):
    """Kill an appending process at random moments; count files that keep their frames."""
    script = tmp_path / "appender.py"
    script.write_text(APPENDER)
    rng = random.Random(seed)
    outcome = {"intact": 0, "unreadable": 0, "lost_or_wrong": 0}
    for i in range(n_kills):
        path = tmp_path / f"kill_{i}.nc"
        proc = subprocess.Popen([sys.executable, str(script), str(path), fmt, netcdf_module.__file__],
                                stdout=subprocess.PIPE, text=True)
        first = proc.stdout.readline()
        assert first.strip() == "0", "the appender did not start"
        time.sleep(rng.uniform(0.0, 0.3))
        os.kill(proc.pid, signal.SIGKILL)
        rest, _ = proc.communicate()  # the rest of the output; closes the pipe
        printed = [int(s) for s in (first + rest).split()]
        committed = printed[-1] + 1  # frames whose append (and flush) returned
        try:
            with xr.open_dataset(path) as ds:
                p = ds["pressure"].values[:committed]
                ok = (ds.sizes["time"] >= committed
                      and all(np.all(np.abs(p[k] - k) < 1e-2) for k in range(committed))
                      and np.array_equal(ds["time"].values[:committed], np.arange(committed))
                      and np.array_equal(ds["mask"].values[:committed, 0, 0], np.arange(committed) % 2))
        except Exception:  # noqa: BLE001 - any failure to open counts as corrupt
            outcome["unreadable"] += 1
            continue
        outcome["intact" if ok else "lost_or_wrong"] += 1
        path.unlink()
    return outcome


def test_sigkill_mid_append_keeps_flushed_frames(tmp_path):
    outcome = kill_and_check(tmp_path, "NETCDF4", 4)
    assert outcome == {"intact": 4, "unreadable": 0, "lost_or_wrong": 0}


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["NETCDF4", "NETCDF3_64BIT_DATA"])
def test_sigkill_survival_statistics(tmp_path, fmt):
    """The measurement behind the choice of format (run with ``-m slow -s``)."""
    outcome = kill_and_check(tmp_path, fmt, 100, seed=1)
    print(f"\n{fmt}: {outcome} after 100 SIGKILLs")
    assert outcome["intact"] == 100


def test_complevel_is_checked_and_reaches_the_file(tmp_path):
    import netCDF4

    spec = {"p": VariableSpec(("time", "x"), "Pa", "pressure", "f4", {}, 2)}
    coords = {"x": (np.arange(4000.0), "m", "x")}
    with pytest.raises(ValueError, match="complevel"):
        FrameWriter(tmp_path / "bad.nc", coords, spec, complevel=0)
    smooth = np.sin(np.arange(4000.0) / 300.0) * 1e3
    for level in (1, 6):
        with FrameWriter(tmp_path / f"l{level}.nc", coords, spec, complevel=level) as w:
            w.append(0.0, p=smooth)
        with netCDF4.Dataset(tmp_path / f"l{level}.nc") as ds:
            assert ds["p"].filters()["complevel"] == level
