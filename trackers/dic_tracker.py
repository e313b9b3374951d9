"""py-pde trackers that run the image correlation frame by frame during a simulation.

:class:`DICTracker` correlates frame ``k−1`` with frame ``k`` at ``t = k · frame_interval``
(warm-started from the previous pair), accumulates the total Lagrangian displacement,
converts to SI units (``x = (col + ½) · pixel_size``) and appends the fields to a NetCDF
file. Its :attr:`~DICTracker.last_result` lets later trackers in the same list (strain,
compaction) use the newest field during the run. :class:`StrainTracker` turns it into
strains [eq:strain]. :func:`run_dic` does the same over a whole film without a PDE.

The pure work is in :class:`DICSequence`; the trackers only connect it to py-pde.
"""

from __future__ import annotations

import os
from typing import Any, Callable

import numpy as np
import xarray as xr
from pde.trackers.base import TrackerBase

from pde_granular.validation import check_positive
from pde_granular.geometry import HeleShawCell
from pde_granular.io.netcdf import FrameWriter
from pde_granular.io.derived import open_stored
from pde_granular.io.schema import (DIC_FILE_VARIABLES, DIC_VARIABLES, INTERVAL,
                                    STRAIN_RATE_VARIABLES, STRAIN_VARIABLES, file_variables,
                                    SUBSET_COORDS, SUBSET_X, SUBSET_Y, select, subset_coords)

from ._base import check_frame_interval_fits, frame_index
from .dic import SplineImage, correlate, subset_grid
from .dic.engine import _PARAM_NAMES
from .displacement import LagrangianAccumulator
from .frames import FrameSource
from .segmentation import segment_channel
from .strain import green_lagrange_strain

__all__ = ["DICSequence", "DICTracker", "StrainTracker", "run_dic"]

def _as_frame_source(frames: Any) -> FrameSource:
    return frames if isinstance(frames, FrameSource) else FrameSource(frames)


class DICSequence:
    """Frame-to-frame correlation of a film with total-displacement bookkeeping.

    Parameters
    ----------
    frames : FrameSource or anything it accepts
    frame_interval : float
        Time between frames [s] (paper: 1e-3).
    cell : HeleShawCell, optional
        Supplies ``pixel_size`` [m/px] (default cell: 0.7 mm/px).
    subset_radius, step : int
        Subset radius and grid spacing [px] (paper: 20 and 3).
    roi : ndarray of bool or callable, optional
        Material region of frame ``k`` (the reference of pair ``k → k+1``): a fixed
        image, or ``roi(k) -> bool image``.
    channel_threshold : float, optional
        If given, pixels segmented as channel (:func:`segment_channel` against
        ``initial_frame``) are removed from the ROI of each reference frame. A run
        that has segmented its film already passes the material region as ``roi``
        instead.
    initial_frame : ndarray, optional
        The film's first image, for ``channel_threshold``; default the frame the
        sequence starts from (a block of a longer film passes the film's own).
    **correlate_kwargs
        Passed to :func:`~trackers.dic.correlate`.
    """

    def __init__(
        self,
        frames: Any,
        frame_interval: float = 1e-3,
        cell: HeleShawCell | None = None,
        *,
        subset_radius: int = 20,
        step: int = 3,
        roi: np.ndarray | Callable[[int], np.ndarray] | None = None,
        channel_threshold: float | None = None,
        initial_frame: np.ndarray | None = None,
        **correlate_kwargs: Any,
    ):
        self.frames = _as_frame_source(frames)
        self.frame_interval = check_positive("frame_interval", frame_interval)
        self.cell = cell if cell is not None else HeleShawCell()
        self.pixel_size = self.cell.pixel_size
        self.subset_radius = int(subset_radius)
        self.step = int(step)
        self.roi = roi
        self.channel_threshold = channel_threshold
        self.correlate_kwargs = correlate_kwargs
        self.xs_px, self.ys_px = subset_grid(self.frames.shape, self.subset_radius, self.step)
        self.x = (self.xs_px + 0.5) * self.pixel_size
        self.y = (self.ys_px + 0.5) * self.pixel_size
        self._first: np.ndarray | None = initial_frame
        self._ref: SplineImage | None = None
        self._ref_index: int | None = None
        self._first_index: int | None = None
        self._previous: xr.Dataset | None = None
        self.accumulator = LagrangianAccumulator(self.xs_px, self.ys_px)
        self.last_result: xr.Dataset | None = None

    def _roi_for(self, k: int, image: np.ndarray) -> np.ndarray | None:
        roi = self.roi(k) if callable(self.roi) else self.roi
        if self.channel_threshold is not None:
            channel = segment_channel(image, self._first, self.channel_threshold)
            roi = ~channel if roi is None else (np.asarray(roi, dtype=bool) & ~channel)
        return roi

    def start(self, k: int) -> None:
        """Use frame ``k`` as the reference of the film (the first frame)."""
        image = self.frames[k]
        if self._first is None:
            self._first = image
        self._ref = SplineImage(image, self.correlate_kwargs.get("interpolation", "bicubic"))
        self._ref_index = int(k)
        self._first_index = int(k)

    def correlate_next(self, k: int) -> xr.Dataset:
        """Correlate the current reference frame with frame ``k``; ``k`` becomes the
        reference of the next pair.

        Returns the pixel result of :func:`~trackers.dic.correlate`, warm-started
        from the previous pair. The totals are not touched: :meth:`record` adds it.
        """
        if self._ref is None:
            self.start(0)
        assert self._ref is not None and self._ref_index is not None
        if k <= self._ref_index:
            raise ValueError(f"frame {k} is not after the current reference frame {self._ref_index}")
        current = SplineImage(self.frames[k], self._ref.order)
        res = correlate(
            self._ref, current, self.subset_radius, self.step,
            roi=self._roi_for(self._ref_index, self._ref.image),
            initial_guess=self._previous, **self.correlate_kwargs,
        )
        res.attrs.update(frame=int(k), reference_frame=int(self._ref_index))
        self._previous = res
        self._ref = current
        self._ref_index = int(k)
        return res

    def record(self, res: xr.Dataset, time: float | None = None) -> xr.Dataset:
        """Add the pixel result of pair ``reference_frame → frame`` to the totals.

        Returns the SI fields of the pair (also kept as :attr:`last_result`).
        """
        k, ref = int(res.attrs["frame"]), int(res.attrs["reference_frame"])
        self.accumulator.add_result(res)
        dt = (k - ref) * self.frame_interval
        dims = (SUBSET_Y, SUBSET_X)
        data = self.si_fields(res, dt)
        variables = {
            name: (dims, data[name], {"units": spec.units, "long_name": spec.long_name})
            for name, spec in DIC_VARIABLES.items()
        }
        for name in ("du_dx", "du_dy", "dv_dx", "dv_dy"):
            if name in res:
                variables[name] = (dims, res[name].values, dict(res[name].attrs))
        t = k * self.frame_interval if time is None else float(time)
        self.last_result = xr.Dataset(
            variables,
            coords={
                name: (name, values, {"units": SUBSET_COORDS[name][0],
                                      "long_name": SUBSET_COORDS[name][1]})
                for name, values in ((SUBSET_Y, self.y), (SUBSET_X, self.x))
            },
            attrs={"time": t, "frame": k, "reference_frame": ref,
                   "frame_interval": dt, "pixel_size": self.pixel_size},
        )
        return self.last_result

    def advance(self, k: int, time: float | None = None) -> xr.Dataset:
        """Correlate the current reference with frame ``k`` and update the totals.

        Returns the SI result (also kept as :attr:`last_result`).
        """
        return self.record(self.correlate_next(k), time)

    @property
    def reference_frame(self) -> int:
        """Index of the current reference frame (-1 before the start)."""
        return -1 if self._ref_index is None else self._ref_index

    def state(self) -> dict[str, np.ndarray]:
        """Everything needed to continue the film after the current reference frame.

        The running totals, the warm start (the last pair's warp parameters, px) and
        the indices of the first and the current reference frame, as plain arrays
        for a run checkpoint; :meth:`restore` takes them back.
        """
        if self._ref_index is None or self._first_index is None:
            raise ValueError("the sequence has not started: there is no state to save")
        out = {
            "dic_total_u": self.accumulator.u.copy(),
            "dic_total_v": self.accumulator.v.copy(),
            "dic_increments": np.int64(self.accumulator.n_increments),
            "dic_first_frame": np.int64(self._first_index),
            "dic_reference_frame": np.int64(self._ref_index),
        }
        if self._previous is not None:
            for name in _PARAM_NAMES:
                if name is not None and name in self._previous:
                    out[f"dic_previous_{name}"] = self._previous[name].values.copy()
        return out

    def restore(self, state: dict[str, np.ndarray]) -> None:
        """Continue from a :meth:`state` saved by an earlier run on the same film."""
        try:
            u, v = np.asarray(state["dic_total_u"]), np.asarray(state["dic_total_v"])
            first, ref = int(state["dic_first_frame"]), int(state["dic_reference_frame"])
        except KeyError as err:
            raise ValueError(f"the DIC state lacks {err}; it was not saved by DICSequence.state") from None
        self.accumulator.restore(u, v, int(state.get("dic_increments", 0)))
        self.start(first)
        self._ref_index = ref
        self._ref = SplineImage(self.frames[ref], self._ref.order)
        previous = {name: (("y", "x"), np.asarray(state[f"dic_previous_{name}"]))
                    for name in _PARAM_NAMES if name is not None and f"dic_previous_{name}" in state}
        self._previous = xr.Dataset(previous, coords={"y": self.ys_px, "x": self.xs_px}) \
            if previous else None
        self.last_result = None

    def si_fields(self, res: xr.Dataset, dt: float) -> dict[str, np.ndarray]:
        """The stored variables of one correlated pair in SI units (m, m/s).

        ``res`` is the pixel result of :func:`~trackers.dic.correlate`, ``dt`` the
        time between its two frames [s]; the totals are the accumulator's.
        """
        ps = self.pixel_size
        return {
            "u": res.u.values * ps,
            "v": res.v.values * ps,
            "u_total": self.accumulator.u * ps,
            "v_total": self.accumulator.v * ps,
            "vx": res.u.values * ps / dt,
            "vy": res.v.values * ps / dt,
            "correlation": res.correlation.values,
            "converged": res.converged.values.astype(np.int8),
        }

    def writer(self, path: str | os.PathLike, **attrs: Any) -> FrameWriter:
        """A :class:`FrameWriter` with this sequence's grid and DIC variables."""
        coords = subset_coords(self.y, self.x)
        variables = dict(DIC_FILE_VARIABLES)
        base = {
            "title": "subset DIC of the packing: displacements, velocities, correlation",
            "subset_radius_px": self.subset_radius,
            "step_px": self.step,
            "pixel_size_m": self.pixel_size,
            "frame_interval_s": self.frame_interval,
            "method": "subset DIC (ZNSSD, IC-GN, first-order shape functions), "
                      "total Lagrangian displacement from frame-to-frame increments",
        }
        base.update(attrs)
        return FrameWriter(path, coords, variables, base)


def file_record(data, interval: float, names) -> dict[str, Any]:
    """The record a file with variables ``names`` takes from one result ``data``.

    ``data`` maps names to arrays (a result dataset or :meth:`DICSequence.si_fields`);
    ``interval`` [s] is the time between its two frames, stored as ``interval`` where
    the file has it (the velocities and strain rates derive from it on reading). A
    file written before they were derived stores them and gets them.
    """
    out: dict[str, Any] = {}
    for name in names:
        if name == INTERVAL:
            out[name] = float(interval)
        else:
            values = data[name]
            out[name] = getattr(values, "values", values)
    return out


class DICTracker(TrackerBase):
    """Correlate the film frame by frame during a py-pde run and store the fields.

    Parameters
    ----------
    frames : FrameSource or anything it accepts, optional
        The film; required before the run starts.
    frame_interval : float
        Time between frames [s]; also the tracker's interrupt interval by default.
    cell : HeleShawCell, optional
        Source of ``pixel_size`` [m/px].
    output : str or Path, optional
        NetCDF file receiving ``u, v, u_total, v_total, correlation, converged`` on
        ``(time, y_subset, x_subset)`` and the pair's ``interval`` [s] on ``time``; the
        velocities ``vx, vy`` are ``u, v / interval``, which
        :func:`pde_granular.io.derived.open_stored` adds on reading. Nothing is stored
        when omitted.
    interrupts : optional
        py-pde interrupt specification; default ``frame_interval``.
    **kwargs
        Passed to :class:`DICSequence` (``subset_radius``, ``step``, ``roi``,
        ``channel_threshold`` and :func:`~trackers.dic.correlate` options).

    Attributes
    ----------
    last_result : xarray.Dataset or None
        The newest field in SI units (no time dimension).
    """


    def __init__(
        self,
        frames: Any = None,
        frame_interval: float = 1e-3,
        cell: HeleShawCell | None = None,
        output: str | os.PathLike | None = None,
        *,
        interrupts: Any = None,
        **kwargs: Any,
    ):
        self.frame_interval = check_positive("frame_interval", frame_interval)
        super().__init__(interrupts=self.frame_interval if interrupts is None else interrupts)
        self.sequence: DICSequence | None = None
        self._frames = frames
        self._cell = cell
        self._kwargs = kwargs
        self.output = output
        self._writer: FrameWriter | None = None
        self._started = False
        self._warned_end = False
        if frames is not None:
            self.sequence = DICSequence(frames, self.frame_interval, cell, **kwargs)

    @property
    def last_result(self) -> xr.Dataset | None:
        return None if self.sequence is None else self.sequence.last_result

    @property
    def writer(self) -> FrameWriter | None:
        """The open output file (None before the run or without ``output``)."""
        return self._writer

    def state(self) -> dict[str, np.ndarray]:
        """The sequence state for a run checkpoint (see :meth:`DICSequence.state`)."""
        assert self.sequence is not None
        return self.sequence.state() if self._started else {}

    def resume(self, state: dict[str, np.ndarray], records: int) -> None:
        """Continue an interrupted run: restore ``state`` and append to the output
        after its first ``records`` frames. Frames up to the restored reference frame
        are skipped."""
        if self.sequence is None:
            raise ValueError("DICTracker.resume needs the film (`frames`)")
        self.sequence.restore(state)
        self._started = True
        if self.output is not None:
            self._writer = FrameWriter(self.output, mode="a", start=int(records))

    def initialize(self, field, info=None) -> float:
        if self.sequence is None:
            raise ValueError(
                "DICTracker needs `frames` (a folder, TIFF stack or array of images) "
                "before the simulation starts"
            )
        check_frame_interval_fits(self.frame_interval, info)
        if self.output is not None and self._writer is None:
            self._writer = self.sequence.writer(self.output)
        return super().initialize(field, info)

    def handle(self, field, t: float) -> None:
        assert self.sequence is not None
        k = frame_index(t, self.frame_interval)
        if not self._started:
            self.sequence.start(k)
            self._started = True
            return
        if k <= self.sequence.reference_frame:
            return  # correlated before a resume
        if k >= len(self.sequence.frames):
            if not self._warned_end:
                self._logger.warning("the film ends at frame %d; t = %g s has no frame",
                                     len(self.sequence.frames) - 1, t)
                self._warned_end = True
            return
        result = self.sequence.advance(k, t)
        if self._writer is not None:
            self._writer.append(t, **file_record(result, result.attrs["frame_interval"],
                                                 self._writer.variables))

    def finalize(self, info=None) -> None:
        if self._writer is not None:
            self._writer.close()
        super().finalize(info)


class StrainTracker(TrackerBase):
    """Strains of the newest :class:`DICTracker` result [eq:strain].

    Stores the Green–Lagrange and small strains of the latest frame-to-frame
    increment (``exx_increment``, …, ``volumetric_increment``: the paper's strain
    maps are incremental, 1 ms, Figs. EF and J), the same strains of the *total*
    displacement since the first frame (``exx_total``, …, ``volumetric_total``) and
    the volumetric and shear strain *rates* of the increment (``volumetric_rate``,
    ``shear_rate`` = increment / frame interval, Fig. EF). The names are those of
    :data:`pde_granular.io.schema.STRAIN_VARIABLES`; :attr:`last_result` holds them
    too. Put it after the DIC tracker in the tracker list so that both run at the
    same frame.

    Parameters
    ----------
    dic_tracker : DICTracker, optional
        Source of ``last_result``; required before the run.
    output : str or Path, optional
        NetCDF file for the strains.
    window_radius : int
        Plane-fit window half width in grid points.
    interrupts : optional
        Default: the DIC tracker's frame interval.
    include : sequence of str, optional
        The variables ``output`` stores (all of them by default); a run keeps the
        ones its figures draw (:data:`pde_granular.io.schema.STRAIN_FIGURE_VARIABLES`),
        the rest follows from ``dic.nc``. A rate is stored as its increment and the
        pair's ``interval`` (:func:`pde_granular.io.schema.file_variables`; readers get
        it back with :func:`pde_granular.io.derived.open_stored`). :attr:`last_result`
        always has all.
    """


    def __init__(
        self,
        dic_tracker: DICTracker | None = None,
        output: str | os.PathLike | None = None,
        *,
        window_radius: int = 2,
        interrupts: Any = None,
        include: Any = None,
    ):
        all_names = {**STRAIN_VARIABLES, **STRAIN_RATE_VARIABLES}
        self.variables = select(all_names, all_names if include is None else include,
                                "strain variables")
        dt = dic_tracker.frame_interval if dic_tracker is not None else 1e-3
        super().__init__(interrupts=dt if interrupts is None else interrupts)
        self.dic_tracker = dic_tracker
        self.output = output
        self.window_radius = int(window_radius)
        self.last_result: xr.Dataset | None = None
        self._writer: FrameWriter | None = None
        self._last_time: float | None = None

    @property
    def writer(self) -> FrameWriter | None:
        """The open output file (None before the run or without ``output``)."""
        return self._writer

    def resume(self, records: int) -> None:
        """Append to the output of an interrupted run after its first ``records`` frames."""
        if self.output is None:
            raise ValueError("StrainTracker.resume needs the `output` file to continue")
        self._writer = FrameWriter(self.output, mode="a", start=int(records))

    def initialize(self, field, info=None) -> float:
        if self.dic_tracker is None or self.dic_tracker.sequence is None:
            raise ValueError("StrainTracker needs a DICTracker with frames (`dic_tracker`)")
        if self.output is not None and self._writer is None:
            seq = self.dic_tracker.sequence
            coords = subset_coords(seq.y, seq.x)
            self._writer = FrameWriter(
                self.output, coords, file_variables(self.variables),
                {"title": "strains of the total displacement and strain rates of the increments",
                 "window_radius": self.window_radius, "equation": "eq:strain"},
            )
        return super().initialize(field, info)

    def compute(self, result: xr.Dataset) -> xr.Dataset:
        """Strain dataset of one SI DIC result."""
        total = green_lagrange_strain(result, u="u_total", v="v_total",
                                      window_radius=self.window_radius)
        inc = green_lagrange_strain(result, u="u", v="v", window_radius=self.window_radius,
                                    frame_interval=result.attrs["frame_interval"])
        out = xr.Dataset(coords=total.coords)
        for name, spec in STRAIN_VARIABLES.items():
            # "exx_total" is the pure function's "exx" of the total displacement
            base, kind = name.rsplit("_", 1)
            var = (total if kind == "total" else inc)[base]
            out[name] = (var.dims, var.values, {"units": spec.units, "long_name": spec.long_name})
        for name in STRAIN_RATE_VARIABLES:
            out[name] = inc[name]
        out.attrs.update(result.attrs)
        return out

    def handle(self, field, t: float) -> None:
        assert self.dic_tracker is not None
        result = self.dic_tracker.last_result
        if result is None or result.attrs.get("time") == self._last_time:
            return  # no new correlation at this frame (first frame, or end of film)
        self._last_time = result.attrs.get("time")
        self.last_result = self.compute(result)
        if self._writer is not None:
            self._writer.append(t, **file_record(self.last_result,
                                                 self.last_result.attrs["frame_interval"],
                                                 self._writer.variables))

    def finalize(self, info=None) -> None:
        if self._writer is not None:
            self._writer.close()
        super().finalize(info)


def run_dic(
    frames: Any,
    frame_interval: float,
    cell: HeleShawCell | None = None,
    output: str | os.PathLike | None = None,
    progress: bool = True,
    **kwargs: Any,
) -> xr.Dataset:
    """Correlate a whole film frame to frame, without a PDE.

    Parameters
    ----------
    frames : FrameSource or anything it accepts
    frame_interval : float
        [s].
    cell : HeleShawCell, optional
        Source of ``pixel_size``.
    output : str or Path, optional
        NetCDF file; the returned dataset is then read back from it.
    progress : bool
        Show a tqdm progress bar.
    **kwargs
        Passed to :class:`DICSequence`.

    Returns
    -------
    xarray.Dataset
        The DIC variables (with ``vx``, ``vy``) on ``(time, y_subset, x_subset)`` in SI
        units, one record per frame ``k ≥ 1`` at ``t = k · frame_interval``; read back
        from ``output`` (with its ``interval``) where one is given.
    """
    from tqdm.auto import tqdm

    seq = DICSequence(frames, frame_interval, cell, **kwargs)
    n = len(seq.frames)
    if n < 2:
        raise ValueError(f"`frames` must hold at least two frames, got {n}")
    seq.start(0)
    writer = seq.writer(output) if output is not None else None
    records = []
    try:
        for k in tqdm(range(1, n), disable=not progress, desc="DIC", unit="frame"):
            res = seq.advance(k)
            if writer is not None:
                writer.append(k * frame_interval,
                              **file_record(res, res.attrs["frame_interval"], writer.variables))
            else:
                records.append(res[list(DIC_VARIABLES)].expand_dims(time=[k * frame_interval]))
    finally:
        if writer is not None:
            writer.close()
    if output is not None:
        with open_stored(output) as ds:
            return ds.load()
    ds = xr.concat(records, dim="time")
    ds["time"].attrs.update(units="s", long_name="time since the start of injection")
    return ds
