"""A pressure run stopped after frame 5 and resumed equals the uninterrupted run."""

from __future__ import annotations

import numpy as np
import xarray as xr
from pde import ScalarField

from pde_granular import HeleShawCell, PorePressurePDE
from pde_granular.io.checkpoint import finish_run, read_manifest, reopen_writers, resume_point, start_run
from pde_granular.app.solver_choice import choose_solver
from pde_granular.virtual.fingers import growing_finger_masks
from trackers.channel_mask import ChannelMaskTracker
from trackers.checkpoint import CheckpointTracker
from trackers.storage import PressureStorageTracker

CELL = HeleShawCell(length=0.1, width=0.04)
N, FRAME = 12, 1e-3
MASKS = growing_finger_masks(CELL.shape, N, seed=0)
SCENE = {"test": {"n_frames": N}}


def run(out, t_stop, resume=False):
    eq = PorePressurePDE(CELL, 1e5, None, porosity=0.56)
    solver, dt, options = choose_solver(eq, FRAME)
    if resume:
        point = resume_point(out, scene=SCENE)
        reopen_writers(out, point)["results.nc"].close()  # status back to running
        eq.set_porosity(point.porosity)
        state, t0 = ScalarField(CELL.grid, point.state), point.t
        storage = PressureStorageTracker(out / "results.nc", eq, FRAME,
                                         resume=(point.records["results.nc"], point.t))
        skip = point.t
    else:
        start_run(out, SCENE, files=["results.nc"])
        state, t0, skip = eq.initial_state(), 0.0, None
        storage = PressureStorageTracker(out / "results.nc", eq, FRAME)
    trackers = [ChannelMaskTracker(MASKS, FRAME, pde=eq, update_porosity=True), storage,
                CheckpointTracker(out, eq, FRAME, writers={"results.nc": storage}, skip_until=skip)]
    eq.solve(state, t_range=(t0, t_stop), dt=dt, solver=solver, backend="numba",
             tracker=trackers, **options)
    if t_stop >= (N - 1) * FRAME * (1 - 1e-12):
        finish_run(out, "complete")


def test_stop_and_resume_equals_uninterrupted(tmp_path):
    run(tmp_path / "ref", (N - 1) * FRAME)
    run(tmp_path / "cut", 5 * FRAME)
    assert read_manifest(tmp_path / "cut")["last_frame"] == 5
    run(tmp_path / "cut", (N - 1) * FRAME, resume=True)
    with xr.open_dataset(tmp_path / "ref" / "results.nc") as a, \
            xr.open_dataset(tmp_path / "cut" / "results.nc") as b:
        assert a.sizes["time"] == N
        for name in ("time", "pressure", "channel_mask", "porosity", "diffusivity"):
            np.testing.assert_array_equal(a[name].values, b[name].values, err_msg=name)
    assert read_manifest(tmp_path / "cut")["status"] == "complete"
