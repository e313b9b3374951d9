"""The run loop: the pressure PDE solved by py-pde with the stage trackers, or, in a
scene without pressure, the same trackers driven frame by frame without a PDE."""

from __future__ import annotations

import contextlib
import logging
from pathlib import Path
from typing import Any

import numpy as np

from ...geometry import HeleShawCell
from ..scenes import Scene

__all__ = ["SolverError", "drive_trackers", "solve_pressure"]


class SolverError(RuntimeError):
    """The chosen py-pde solver could not integrate the scene; the message says what to change."""


class _DropTrackerTime(logging.Filter):
    """Drops py-pde's "Spent more time on handling trackers" notice: in this run the
    trackers do the image correlation, so they are meant to take the time."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not record.getMessage().startswith("Spent more time on handling trackers")


@contextlib.contextmanager
def _quiet_tracker_time():
    logger = logging.getLogger("pde.solvers.controller")
    drop = _DropTrackerTime()
    logger.addFilter(drop)
    try:
        yield
    finally:
        logger.removeFilter(drop)


def drive_trackers(trackers: list, n_frames: int, frame_interval: float, progress: bool) -> None:
    """Call the trackers at every frame time as a py-pde run would, with no state."""
    from tqdm.auto import tqdm

    info: dict[str, Any] = {"controller": {"t_start": 0.0, "t_end": (n_frames - 1) * frame_interval}}
    for tracker in trackers:
        tracker.initialize(None, info)
    try:
        for k in tqdm(range(n_frames), disable=not progress, desc="frames", unit="frame"):
            for tracker in trackers:
                tracker.handle(None, k * frame_interval)
    finally:
        for tracker in trackers:
            tracker.finalize(info)


def solve_pressure(eq, scene: Scene, cell: HeleShawCell, trackers: list, *, storage: Any,
                   checkpoint: dict[str, Any] | None, point: Any, output: Path,
                   progress: bool, edge_fractions: np.ndarray | None = None
                   ) -> tuple[str, float | None]:
    """Solve the PDE over the film with ``trackers``; returns the solver and its step.

    ``edge_fractions`` (``[frame, 4, x, y]``, the channel edges the mask tracker will
    set) bound the step of a fixed-step solver over the whole run.

    ``checkpoint`` (``writers`` and the DIC ``extra`` state) adds the per-frame
    checkpoint tracker, last in the list so that every file has flushed the frame
    when it commits; ``point`` continues a checkpoint.
    """
    from ..solver_choice import choose_solver

    tm, solver_table = scene.time, scene.solver
    solver, dt, options = choose_solver(eq, tm.frame_interval, solver_table.name,
                                        solver_table.tolerance, solver_table.dt,
                                        edge_fractions=edge_fractions)
    storage.attrs["solver_name"] = solver
    state, t_start = eq.initial_state(), 0.0
    trackers = list(trackers)
    if checkpoint is not None:
        from pde import ScalarField
        from trackers.checkpoint import CheckpointTracker

        from ...io.checkpoint import solver_stats_from_extra

        if point is not None:
            eq.set_porosity(point.porosity, update_diffusivity=False)
            eq.set_diffusivity(point.diffusivity)
            state, t_start = ScalarField(cell.grid, point.state), point.t
        trackers.append(CheckpointTracker(
            output, eq, tm.frame_interval,
            interrupts=tm.frame_interval * scene.analyses.store_every,
            writers=checkpoint["writers"], extra=checkpoint["extra"],
            solver_before=None if point is None else solver_stats_from_extra(point.extra),
            skip_until=None if point is None else point.t))
    if progress:
        from trackers.progress import FrameProgressTracker

        trackers.append(FrameProgressTracker(tm.n_frames, tm.frame_interval, "pressure and DIC"))
    from pde.solvers.base import ConvergenceError

    try:
        with _quiet_tracker_time():
            eq.solve(state, t_range=(t_start, (tm.n_frames - 1) * tm.frame_interval), dt=dt,
                     solver=solver, backend="numba", tracker=trackers, **options)
    except ConvergenceError as err:
        raise SolverError(
            f"the solver {solver!r} did not converge at step {dt} s ({err}); use [solver] "
            "name = 'auto' (the exponential integrator for this stiff problem) or a smaller "
            "[solver] dt") from err
    stop = eq.diagnostics.get("controller", {})
    if stop.get("stop_reason") == "User interrupted simulation":
        # py-pde ends its loop quietly on Ctrl-C; the run is not complete
        raise KeyboardInterrupt(
            f"simulation interrupted at t = {eq.diagnostics.get('last_tracker_time')} s")
    return solver, dt
