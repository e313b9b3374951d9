"""Commit each frame of a py-pde run to the run checkpoint, so it can be resumed."""

from __future__ import annotations

import os
from typing import Any, Callable, Mapping

import numpy as np
from pde.trackers.base import InfoDict, TrackerBase

from pde_granular.validation import check_positive
from pde_granular.io.checkpoint import accumulate_solver_info, commit_frame, read_manifest

from ._base import frame_index

__all__ = ["CheckpointTracker"]


class CheckpointTracker(TrackerBase):
    """Write ``checkpoint.npz`` and ``manifest.json`` after every frame.

    Put it *last* in the tracker list: py-pde runs trackers in list order, so when it
    fires, every storing tracker has appended (and flushed) the records of this frame,
    which is the commit order :mod:`pde_granular.io.checkpoint` relies on.

    Parameters
    ----------
    output : path
        Run directory prepared by :func:`~pde_granular.io.checkpoint.start_run` (or
        reopened by :func:`~pde_granular.io.checkpoint.reopen_writers`).
    pde : PorePressurePDE
        Source of the porosity and diffusivity stored with the state.
    frame_interval : float
        Time between frames [s].
    writers : mapping
        ``file name -> object with a FrameWriter`` (``.writer`` attribute) or a
        FrameWriter itself, one per NetCDF file of the run.
    extra : callable, optional
        ``extra() -> dict of arrays`` of further state (e.g. the DIC accumulator).
    solver_before : dict, optional
        Solver statistics of the earlier pieces of a resumed run; every commit stores
        them accumulated with this piece's (``solver_*`` in the checkpoint).
    skip_until : float, optional
        Frames at or before this time are not committed again (a resumed run fires
        its trackers at its start time, which was committed before the stop).
    interrupts : float, optional
        Time between commits [s]; default ``frame_interval``. A run that stores every
        n-th frame commits at those, while the committed frame index stays that of
        the film (``t / frame_interval``).
    """


    def __init__(self, output: str | os.PathLike = ".", pde=None, frame_interval: float = 1e-3,
                 *, writers: Mapping[str, Any] | None = None,
                 extra: Callable[[], dict[str, Any]] | None = None,
                 solver_before: dict[str, Any] | None = None,
                 skip_until: float | None = None, interrupts: float | None = None):
        self.frame_interval = check_positive("frame_interval", frame_interval)
        super().__init__(interrupts=self.frame_interval if interrupts is None
                         else check_positive("interrupts", interrupts))
        self.output = output
        self.pde = pde
        self.writers = dict(writers or {})
        self.extra = extra
        self.solver_before = dict(solver_before or {})
        self.skip_until = skip_until
        self._info: InfoDict | None = None
        self._manifest: dict[str, Any] | None = None

    def initialize(self, field, info: InfoDict | None = None) -> float:
        if self.pde is None:
            raise ValueError("CheckpointTracker needs the PorePressurePDE: pass `pde=`")
        self._manifest = read_manifest(self.output)
        self._info = info
        return super().initialize(field, info)

    def _solver_stats(self) -> dict[str, Any]:
        live = (self._info or {}).get("solver", {})
        stats = accumulate_solver_info(self.solver_before, live)
        return {f"solver_{k}": np.asarray(v) for k, v in stats.items()
                if isinstance(v, (int, float, np.number)) and not isinstance(v, bool)}

    def _records(self) -> dict[str, int]:
        out = {}
        for name, holder in self.writers.items():
            writer = getattr(holder, "writer", holder)
            out[name] = 0 if writer is None else int(writer.n_frames)
        return out

    def handle(self, field, t: float) -> None:
        if self.skip_until is not None and t <= self.skip_until + 1e-9 * self.frame_interval:
            return
        k = frame_index(t, self.frame_interval)
        self._manifest = commit_frame(
            self.output, k, t, field.data, porosity=self.pde.porosity,
            diffusivity=self.pde.diffusivity_value, records=self._records(),
            manifest=self._manifest, **self._solver_stats(),
            **(self.extra() if self.extra else {}))
