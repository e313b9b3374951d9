"""Stage 5, fields derived from the stored files: profiles, rheology and patterns.

Each reads what the run stored and writes one file; nothing here needs the live
run, so a resumed run recomputes them from the whole files.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import xarray as xr

from ...io.derived import open_stored
from ...io.netcdf import write_dataset

__all__ = ["at_stored_frames", "write_patterns", "write_profiles", "write_rheology"]


def at_stored_frames(dic: xr.Dataset, pressure: xr.Dataset, frame_interval: float) -> xr.Dataset:
    """The DIC frames at which the pressure was stored (all of them unless
    ``store_every > 1``): fits and figures need ∇P at the DIC frame."""
    frames = np.rint(dic["time"].values / frame_interval)
    stored = np.isin(frames, np.rint(pressure["time"].values / frame_interval))
    return dic if stored.all() else dic.isel(time=np.flatnonzero(stored))


def write_profiles(results: Path, path: Path) -> Path:
    """Width-averaged profiles and characteristic depths of every stored frame."""
    from ...analysis import depth_analysis

    with xr.open_dataset(results) as pressure:
        analysis = depth_analysis(pressure)
    analysis.attrs["title"] = "pressure profiles and characteristic depths"
    analysis["time"].attrs.update(units="s", long_name="time since the start of injection")
    analysis["x"].attrs.update(units="m", long_name="distance from the inlet along the flow")
    write_dataset(analysis, path)
    return path


def write_rheology(results: Path, dic_path: Path, compaction_path: Path | None, path: Path, *,
                   pixel_size: float, frame_interval: float, window: int | None = None) -> Path:
    """Bingham fits of every DIC frame (the all-points and the mobilised-points fit) and
    C_dir per frame and per 2.5 % of channel growth, stored.

    The velocities are averaged over ``window`` DIC frames first (default the
    paper's 10 ms, :func:`trackers.coupling.windowed_velocity`), over the whole DIC
    file, before the frames with a stored pressure are selected.
    """
    from trackers.coupling import rheology_dataset, windowed_velocity

    t_c = math.nan
    if compaction_path is not None:
        with xr.open_dataset(compaction_path) as compaction:
            t_c = float(compaction.attrs.get("compaction_time", math.nan))
    with xr.open_dataset(results) as pressure, open_stored(dic_path) as dic:
        averaged = windowed_velocity(dic, window)
        rheo = rheology_dataset(pressure, at_stored_frames(averaged, pressure, frame_interval),
                                threshold=pixel_size / 10,
                                compaction_time=t_c if math.isfinite(t_c) else None)
    rheo["time"].attrs.update(units="s", long_name="time since the start of injection")
    write_dataset(rheo, path)
    return path


def write_patterns(results: Path, path: Path) -> Path:
    """Tip, length, finger count and fractal dimension of every stored channel."""
    from trackers.patterns import patterns_from_dataset

    with xr.open_dataset(results) as pressure:
        patterns = patterns_from_dataset(pressure)
    patterns["time"].attrs.update(units="s", long_name="time since the start of injection")
    patterns.attrs["title"] = "channel patterns: tip, length, fingers, box-counting dimension"
    write_dataset(patterns, path)
    return path
