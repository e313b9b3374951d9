"""Replay a stored DIC file frame by frame, as if the correlation ran in the loop.

When the correlation of a film was done beforehand (for instance distributed over a
Dask cluster by :func:`pde_granular.app.distributed.correlate_sequence`), the trackers
that consume DIC results — strains, the compaction zone, the velocity fed to the
pressure equation — read them from the file through this tracker, which offers the
same ``last_result`` as :class:`~trackers.dic_tracker.DICTracker`.
"""

from __future__ import annotations

import os
from types import SimpleNamespace

import numpy as np
import xarray as xr
from pde.trackers.base import InfoDict, TrackerBase

from pde_granular.io.derived import open_stored
from pde_granular.io.schema import subset_dims
from pde_granular.validation import check_positive

from ._base import frame_index

__all__ = ["DICReplayTracker"]


class DICReplayTracker(TrackerBase):
    """Offer the record of frame k of a DIC file as ``last_result`` at ``t = k Δt``.

    Parameters
    ----------
    path : str or Path
        DIC file (dims ``time, y, x``; record at ``t = k · frame_interval`` for the
        pair ``k−1 → k``).
    frame_interval : float
        [s]
    """


    def __init__(self, path: str | os.PathLike | None = None, frame_interval: float = 1e-3):
        self.frame_interval = check_positive("frame_interval", frame_interval)
        super().__init__(interrupts=self.frame_interval)
        self.path = path
        self.last_result: xr.Dataset | None = None
        self.sequence: SimpleNamespace | None = None
        self._ds: xr.Dataset | None = None
        self._frames: dict[int, int] = {}
        if path is not None:
            self._open()

    def _open(self) -> None:
        self._ds = open_stored(self.path)
        times = np.asarray(self._ds["time"], dtype=float)
        self._frames = {int(round(t / self.frame_interval)): i for i, t in enumerate(times)}
        ydim, xdim = subset_dims(self._ds)
        self.sequence = SimpleNamespace(x=self._ds[xdim].values, y=self._ds[ydim].values)

    def initialize(self, field, info: InfoDict | None = None) -> float:
        if self.path is None:
            raise ValueError("DICReplayTracker needs the DIC file: pass `path`")
        if self._ds is None:
            self._open()
        return super().initialize(field, info)

    def handle(self, field, t: float) -> None:
        assert self._ds is not None
        index = self._frames.get(frame_index(t, self.frame_interval))
        if index is None:
            return  # frame 0 (no pair yet) or past the film
        record = self._ds.isel(time=index).load().drop_vars("time")
        record.attrs.update(self._ds.attrs, time=float(t), frame_interval=self.frame_interval)
        self.last_result = record

    def finalize(self, info: InfoDict | None = None) -> None:
        if self._ds is not None:
            self._ds.close()
        super().finalize(info)
