"""Stage 5b, the run's own pressure error: its first frames again on a finer grid.

The comparison with a virtual experiment's truth measures the whole chain; this
stage measures the pressure discretisation alone, and independently of the run's
solver (:func:`pde_granular.references.grid_error.grid_error_estimate`: a grid twice
as fine, integrated by the paper's Crank–Nicolson scheme). It runs on what the run stored, plus the
image masks when the channel came from camera frames.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import xarray as xr

from ...geometry import HeleShawCell

__all__ = ["ERROR_FRAMES", "pressure_error_estimate"]

#: frames repeated on the fine grid: the channel grows from the first ones, where the
#: gradients next to it are steepest and the error is largest
ERROR_FRAMES = 20


def pressure_error_estimate(results: Path, cell: HeleShawCell, frame_interval: float,
                            plan: dict[str, bool], image_masks=None,
                            n_frames: int = ERROR_FRAMES) -> dict:
    """The estimate of eq:richardson for the first ``n_frames`` stored frames.

    Returns a dict with the estimate (see ``grid_error_estimate``), or with only a
    ``skipped`` reason when the run is not a pure diffusion with uniform D stored at
    every frame (the estimate integrates that equation).
    """
    from ...references.grid_error import grid_error_estimate

    if plan.get("advection") or plan.get("compaction_source") or plan.get("nonlinear"):
        return {"skipped": "the estimate covers pure diffusion only"}
    with xr.open_dataset(results) as ds:
        times = ds["time"].values
        n = min(n_frames, times.size)
        if n < 2 or ds["diffusivity"].ndim != 1:
            return {"skipped": "needs two stored frames and a uniform diffusivity"}
        if not np.allclose(np.diff(times[:n]), frame_interval, rtol=1e-6):
            return {"skipped": "needs the pressure stored at every frame"}
        pressure = ds["pressure"].values[:n]
        masks = ds["channel_mask"].values[:n].astype(bool)
        d = ds["diffusivity"].values[:n]
        p_in = float(ds.attrs["p_in"])
    images = None if image_masks is None else np.asarray(image_masks[:n], bool)
    return grid_error_estimate(cell, p_in, pressure, masks, d, frame_interval,
                               image_masks=images)
