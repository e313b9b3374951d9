"""py-pde trackers that analyse a run frame by frame and store the results.

Both trackers are thin wrappers around the pure functions of
:mod:`trackers.compaction` and :mod:`pde_granular.analysis.profiles`; the numbers are
the same whether computed live or afterwards from stored files.

Analysis files
--------------
:class:`CompactionTracker` writes (dims ``time, y, x``; coordinates in m and s):

==================  ============  ========  ==========================================
variable            dims          units     meaning
==================  ============  ========  ==========================================
``compacted_zone``  time, y, x    1 (int8)  1 inside the compacted zone (appendix A2)
``front_depth``     time          m         most advanced x of the zone (NaN: none)
``zone_area``       time          m2        area of the zone
``front_speed``     time          m s-1     d front / dt, written when the run ends
``outlet_edge``     time          m         the outlet as the DIC sees it (last column
                                            with data, :func:`~trackers.compaction.outlet_edge`)
==================  ============  ========  ==========================================

global attributes ``compaction_time`` [s] (first frame with the front at the outlet
edge, NaN if never; see :mod:`trackers.compaction`), ``footprint`` [m] (the subset
radius that bounds the edge), ``mean_front_speed`` and ``mean_front_speed_error`` [m/s] (straight-
line fit over the frames with a zone up to ``t_c``), ``displacement_threshold`` [m],
``closing_radius`` [m], ``outlet_x`` [m].

:class:`PressureAnalysisTracker` writes (dims ``time, x``):

=====================  ==========  =====  ===========================================
variable               dims        units  meaning
=====================  ==========  =====  ===========================================
``pressure_profile``   time, x     Pa     width-averaged diffusing pressure P_x
``depth_diffusing``    time        m      s_D, where P_x = p_in/e
``laplace_profile``    time, x     Pa     width-averaged Laplace pressure (optional)
``depth_laplace``      time        m      s_L (optional)
``depth_difference``   time        m      s_L − s_D (optional)
=====================  ==========  =====  ===========================================

with the global attribute ``p_in`` [Pa]. These names are what
:mod:`pde_granular.app.figures` reads from an analysis dataset.
"""

from __future__ import annotations

import math
import os
from typing import Any, Callable

import numpy as np
import xarray as xr
from pde.trackers.base import InfoDict, TrackerBase

from pde_granular.validation import check_positive
from pde_granular.analysis.profiles import (
    characteristic_depth,
    profiles_dataset,
    width_averaged_profile,
)
from pde_granular.io.netcdf import FrameWriter
from pde_granular.io.schema import (COMPACTION_VARIABLES, PROFILE_VARIABLES, select, subset_coords,
                                    subset_dims)

from .compaction import (
    CLOSING_RADIUS,
    DISPLACEMENT_THRESHOLD,
    check_total_displacement,
    compacted_zone,
    compaction_time,
    front_depth,
    front_speed,
    mean_front_speed,
    outlet_edge,
    subset_footprint,
    zone_area,
)

__all__ = ["CompactionTracker", "PressureAnalysisTracker"]


def _uniform_step(coord: np.ndarray, name: str) -> float:
    steps = np.diff(coord)
    if coord.size < 2 or np.any(steps <= 0) or np.ptp(steps) > 1e-6 * steps.mean():
        raise ValueError(f"the DIC coordinate `{name}` must be uniformly increasing (m)")
    return float(steps.mean())


class CompactionTracker(TrackerBase):
    """Compacted zone, front depth and area from a DIC tracker's total displacement.

    At each interrupt the tracker reads ``dic_tracker.last_result``, an
    ``xarray.Dataset`` with ``u_total`` and ``v_total`` [m] on coordinates ``y``,
    ``x`` [m] (no time dimension), and runs :func:`~trackers.compaction.compacted_zone`
    on ``|u_total|``. Place it after the DIC tracker in the tracker list so that it
    sees the result of the same frame; a result already processed (the same object)
    or a missing one (``None``) is skipped. When the run ends the front speed and the
    compaction time ``t_c`` are computed and stored.

    Parameters
    ----------
    dic_tracker : object, optional
        Anything with a ``last_result`` attribute as above; may also be assigned
        later (``tracker.dic_tracker = ...``). Without it the tracker records nothing.
    path : str or Path, optional
        NetCDF output (schema in the module docstring); None keeps results in memory
        only (see :meth:`dataset`).
    threshold : float
        Displacement threshold [m] (paper: 70 µm).
    closing_radius : float
        Closing radius [m] (paper: 1 cm), converted with the DIC point spacing.
    outlet_x : float, optional
        x counted as the outlet for ``t_c`` [m]; default the last DIC column (DIC
        subsets cannot reach the wall).
    footprint : float, optional
        Subset radius [m]: the outlet edge of a frame is the last column with data,
        but no more than this before the last column (:mod:`trackers.compaction`).
        Default the DIC's subset radius (from the DIC tracker's sequence or the
        result's attributes), else half a point spacing.
    interrupts : float
        Time between analyses [s] (default one 1 ms frame).
    store_zone : bool
        Also store the binary zone of every frame.
    """


    def __init__(
        self,
        dic_tracker: Any = None,
        path: str | os.PathLike | None = None,
        *,
        threshold: float = DISPLACEMENT_THRESHOLD,
        closing_radius: float = CLOSING_RADIUS,
        outlet_x: float | None = None,
        footprint: float | None = None,
        interrupts: float = 1e-3,
        store_zone: bool = True,
    ):
        super().__init__(interrupts=interrupts)
        self.dic_tracker = dic_tracker
        self.path = path
        self.threshold = check_positive("threshold", threshold)
        self.closing_radius = check_positive("closing_radius", closing_radius, allow_zero=True)
        self.outlet_x = None if outlet_x is None else check_positive("outlet_x", outlet_x)
        self.footprint = None if footprint is None else check_positive("footprint", footprint)
        self.store_zone = bool(store_zone)
        self.writer: FrameWriter | None = None
        self.times: list[float] = []
        self.fronts: list[float] = []
        self.areas: list[float] = []
        self.edges: list[float] = []
        self.last_zone: np.ndarray | None = None
        self.x: np.ndarray | None = None
        self.y: np.ndarray | None = None
        self._last_seen: Any = None
        self.compaction_time = math.nan

    def resume(self, records: int) -> None:
        """Continue the file of an interrupted run after its first ``records`` frames.

        The committed fronts and areas are read back, so that the front speed and
        ``t_c`` written at the end cover the whole run; later records (written after
        the last commit) are overwritten.
        """
        if self.path is None:
            raise ValueError("CompactionTracker.resume needs the `path` of the file to continue")
        with xr.open_dataset(self.path) as ds:
            part = ds.isel(time=slice(0, int(records)))
            self.times = [float(t) for t in part["time"].values]
            self.fronts = [float(f) for f in part["front_depth"].values]
            self.areas = [float(a) for a in part["zone_area"].values]
            self.edges = ([float(e) for e in part["outlet_edge"].values]
                          if "outlet_edge" in part else [math.nan] * len(self.times))
            self.footprint = ds.attrs.get("footprint", self.footprint)
            ydim, xdim = subset_dims(ds)
            self.x, self.y = ds[xdim].values.copy(), ds[ydim].values.copy()
        self.writer = FrameWriter(self.path, mode="a", start=int(records))

    def _open(self, x: np.ndarray, y: np.ndarray) -> None:
        names = ["front_depth", "zone_area", "front_speed", "outlet_edge"] + (
            ["compacted_zone"] if self.store_zone else [])
        variables = select(COMPACTION_VARIABLES, names)
        self.writer = FrameWriter(
            self.path,
            subset_coords(y, x),
            variables,
            {"title": "compacted zone of the packing (appendix A2)",
             "displacement_threshold": self.threshold,
             "closing_radius": self.closing_radius},
        )

    def handle(self, field, t: float) -> None:
        result = getattr(self.dic_tracker, "last_result", None)
        if result is None or result is self._last_seen:
            return
        self._last_seen = result
        check_total_displacement(result)
        ydim, xdim = subset_dims(result)
        x = np.asarray(result[xdim], dtype=float)
        y = np.asarray(result[ydim], dtype=float)
        if self.footprint is None:
            # also after a resume, whose file may not hold it yet (written at the end)
            self.footprint = self._dic_footprint(result)
        if self.x is None:
            self.x, self.y = x, y
            if self.path is not None:
                self._open(x, y)
        elif x.shape != self.x.shape or not np.allclose(x, self.x) or not np.allclose(y, self.y):
            raise ValueError("the DIC points changed during the run; the zone needs a fixed grid")
        dx, dy = _uniform_step(x, "x"), _uniform_step(y, "y")
        mag = np.hypot(result["u_total"].transpose(ydim, xdim).values,
                       result["v_total"].transpose(ydim, xdim).values)
        zone = compacted_zone(mag, self.threshold, self.closing_radius / dx)
        front = front_depth(zone, x, mag, self.threshold)
        area = zone_area(zone, (dx, dy))
        edge = outlet_edge(mag, x, self.outlet_tolerance_radius(dx))
        self.times.append(float(t))
        self.fronts.append(front)
        self.areas.append(area)
        self.edges.append(edge)
        self.last_zone = zone
        if self.writer is not None:
            data = {"front_depth": front, "zone_area": area, "outlet_edge": edge}
            if self.store_zone:
                data["compacted_zone"] = zone.astype(np.int8)
            self.writer.append(t, **data)

    def _dic_footprint(self, result) -> float | None:
        # the live sequence knows its subsets; a replayed file carries them as attributes
        seq = getattr(self.dic_tracker, "sequence", None)
        if seq is not None and hasattr(seq, "subset_radius") and hasattr(seq, "pixel_size"):
            return float(seq.subset_radius) * float(seq.pixel_size)
        try:
            return subset_footprint(result)
        except KeyError:
            return None

    def outlet_tolerance_radius(self, dx: float) -> float:
        """How far the outlet edge may lie before the last DIC column [m]."""
        return self.footprint if self.footprint is not None else 0.5 * dx

    def _summary(self) -> tuple[np.ndarray, float, float, float, float]:
        times = np.asarray(self.times)
        fronts = np.asarray(self.fronts)
        if times.size == 0:
            return np.zeros(0), math.nan, math.nan, math.nan, math.nan
        speed = front_speed(fronts, times) if times.size > 1 else np.full(1, np.nan)
        dx = _uniform_step(self.x, "x")
        outlet = float(self.x[-1]) if self.outlet_x is None else self.outlet_x
        # frames of a file from before the outlet edge was stored count the last column
        edges = np.where(np.isfinite(self.edges), self.edges, float(self.x[-1]))
        edge = edges if self.outlet_x is None else outlet
        t_c = compaction_time(fronts, times, edge, tolerance=0.5 * dx)
        # after t_c the front is stuck at the outlet: fit only the approach
        v, dv = mean_front_speed(fronts, times, t_end=None if math.isnan(t_c) else t_c)
        return speed, t_c, v, dv, outlet

    def finalize(self, info: InfoDict | None = None) -> None:
        speed, t_c, v, dv, outlet = self._summary()
        self.compaction_time = t_c
        if self.writer is not None:
            if speed.size:
                self.writer.write_series(front_speed=speed)
            self.writer.set_attrs(compaction_time=t_c, compaction_time_units="s",
                                  mean_front_speed=v, mean_front_speed_error=dv,
                                  outlet_x=outlet,
                                  footprint=self.outlet_tolerance_radius(_uniform_step(self.x, "x")))
            self.writer.close()
        super().finalize(info)

    def dataset(self) -> xr.Dataset:
        """Results so far as an ``xarray.Dataset`` (same names as the file, no zones)."""
        speed, t_c, v, dv, outlet = self._summary()
        return xr.Dataset(
            {
                "front_depth": ("time", np.asarray(self.fronts, float), {
                    "units": "m", "long_name": "depth of the compaction front"}),
                "zone_area": ("time", np.asarray(self.areas, float), {
                    "units": "m2", "long_name": "area of the compacted zone"}),
                "front_speed": ("time", speed, {
                    "units": "m s-1", "long_name": "speed of the compaction front"}),
                "outlet_edge": ("time", np.asarray(self.edges, float), {
                    "units": "m", "long_name": "outlet as the DIC sees it"}),
            },
            coords={"time": ("time", np.asarray(self.times, float), {"units": "s"})},
            attrs={"compaction_time": t_c, "mean_front_speed": v,
                   "mean_front_speed_error": dv, "outlet_x": outlet},
        )


class PressureAnalysisTracker(TrackerBase):
    """Width-averaged profiles and characteristic depths of the live pressure field.

    Parameters
    ----------
    path : str or Path, optional
        NetCDF output (schema in the module docstring); None keeps results in memory.
    pde : PorePressurePDE, optional
        The equation being solved; supplies ``p_in``, ``p_out`` and the current
        ``channel_mask`` passed to ``laplace``.
    p_in : float, optional
        Inlet pressure [Pa] when no ``pde`` is given.
    laplace : callable, optional
        ``laplace(channel_mask) -> ScalarField or array [x, y]``: the steady field of
        the current frame (``channel_mask`` is ``pde.channel_mask``, or None without
        a pde), e.g. ``lambda m: steady_pressure(cell, p_in, m)``.
    interrupts : float
        Time between analyses [s] (default one 1 ms frame).
    """


    def __init__(
        self,
        path: str | os.PathLike | None = None,
        pde: Any = None,
        *,
        p_in: float | None = None,
        laplace: Callable[[np.ndarray | None], Any] | None = None,
        interrupts: float = 1e-3,
    ):
        super().__init__(interrupts=interrupts)
        self.path = path
        self.pde = pde
        self.p_in = None if p_in is None else check_positive("p_in", p_in)
        self.laplace = laplace
        self.writer: FrameWriter | None = None
        self.x: np.ndarray | None = None
        self.times: list[float] = []
        self.profiles: list[np.ndarray] = []
        self.laplace_profiles: list[np.ndarray] = []
        self.depths: list[float] = []
        self.laplace_depths: list[float] = []

    def initialize(self, field, info: InfoDict | None = None) -> float:
        if self.p_in is None:
            if self.pde is None:
                raise ValueError(
                    "PressureAnalysisTracker needs the inlet pressure: pass `pde=` (the "
                    "PorePressurePDE) or `p_in=` [Pa]"
                )
            self.p_in = float(self.pde.p_in)
        data = getattr(field, "data", None)
        if data is None or np.ndim(data) != 2:
            raise TypeError("PressureAnalysisTracker expects a 2-D py-pde ScalarField")
        self.x = np.asarray(field.grid.axes_coords[0], dtype=float)
        if self.path is not None:
            names = ["pressure_profile", "depth_diffusing"] + (
                [] if self.laplace is None else ["laplace_profile", "depth_laplace", "depth_difference"])
            variables = select(PROFILE_VARIABLES, names)
            self.writer = FrameWriter(
                self.path, {"x": (self.x, "m", "distance from the inlet along the flow")},
                variables, {"title": "pressure profiles and characteristic depths",
                            "p_in": self.p_in},
            )
        return super().initialize(field, info)

    def handle(self, field, t: float) -> None:
        profile = width_averaged_profile(field)
        depth = characteristic_depth(profile, self.x, self.p_in)
        self.times.append(float(t))
        self.profiles.append(profile)
        self.depths.append(depth)
        data = {"pressure_profile": profile, "depth_diffusing": depth}
        if self.laplace is not None:
            mask = None if self.pde is None else self.pde.channel_mask
            lap = self.laplace(mask)
            lap_profile = width_averaged_profile(lap)
            if lap_profile.shape != profile.shape:
                raise ValueError(
                    f"`laplace` returned a field of shape {np.shape(getattr(lap, 'data', lap))}, "
                    f"expected the grid shape {np.shape(field.data)}"
                )
            lap_depth = characteristic_depth(lap_profile, self.x, self.p_in)
            self.laplace_profiles.append(lap_profile)
            self.laplace_depths.append(lap_depth)
            data.update(laplace_profile=lap_profile, depth_laplace=lap_depth,
                        depth_difference=lap_depth - depth)
        if self.writer is not None:
            self.writer.append(t, **data)

    def finalize(self, info: InfoDict | None = None) -> None:
        if self.writer is not None:
            self.writer.close()
        super().finalize(info)

    def dataset(self) -> xr.Dataset:
        """Results so far as an ``xarray.Dataset`` (same names as the file)."""
        n_x = 0 if self.x is None else self.x.size
        time = xr.DataArray(np.asarray(self.times, float), dims="time", attrs={"units": "s"})
        x = xr.DataArray(np.zeros(0) if self.x is None else self.x, dims="x", attrs={"units": "m"})
        return profiles_dataset(
            time, x, self.p_in if self.p_in is not None else math.nan,
            np.reshape(self.profiles, (len(self.times), n_x)),
            np.asarray(self.laplace_profiles) if self.laplace_profiles else None)
