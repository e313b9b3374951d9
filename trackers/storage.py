"""Store the pressure field of a run frame by frame in a NetCDF file."""

from __future__ import annotations

import os
from typing import Any

import numpy as np
from pde.trackers.base import InfoDict, TrackerBase

from pde_granular.validation import check_positive
from pde_granular.io.checkpoint import accumulate_solver_info, package_versions
from pde_granular.io.netcdf import FrameWriter, VariableSpec
from pde_granular.io.schema import PRESSURE_VARIABLES, digits_for, select, with_digits

from ._base import frame_index

__all__ = ["PressureStorageTracker", "pressure_file_schema", "software_versions"]


def software_versions() -> dict[str, str]:
    """Versions of the packages that shape the numbers, as ``version_<name>`` attributes."""
    return {f"version_{pkg.replace('-', '_')}": v for pkg, v in package_versions().items()}


def pressure_file_schema(include: tuple[str, ...]) -> dict[str, VariableSpec]:
    """Variables of a pressure file; ``include`` selects among them."""
    return select(PRESSURE_VARIABLES, include, "pressure variables")


class PressureStorageTracker(TrackerBase):
    """Append the pressure (and mask, porosity, diffusivity) of each frame to NetCDF.

    The file has dims ``time, x, y`` with coordinates in metres and seconds, ``units``
    and ``long_name`` on every variable, and the run parameters as global attributes.
    Each frame is flushed to disk as soon as it is written. The state at frame time
    ``t_k`` is stored after the channel of frame k was injected, so ``pressure`` and
    ``channel_mask`` of one record are consistent (P = p_in inside the mask).

    Parameters
    ----------
    path : str or Path
        Output file.
    pde : PorePressurePDE
        The equation being solved (for mask, porosity, diffusivity and parameters).
    frame_interval : float
        Time between stored frames [s].
    include : tuple of str
        Variables to store, among ``pressure``, ``channel_mask``, ``porosity``,
        ``diffusivity`` and ``laplace_pressure``.
    laplace : callable, optional
        ``laplace(channel_mask) -> array`` giving the steady field of each frame;
        required when ``laplace_pressure`` is included.
    attrs : dict, optional
        Extra global attributes (scene description, ...).
    pressure_dtype : str
        Storage type of ``pressure`` and ``laplace_pressure`` (``"f8"`` or ``"f4"``).
    pressure_rounding : float, optional
        Largest rounding error [Pa] allowed in the stored pressures (netCDF4's
        quantisation, which makes them compress several times better); None stores
        every bit. The run uses :data:`pde_granular.io.schema.PRESSURE_ROUNDING` · p_in.
    resume : (int, float), optional
        Committed records and time of an interrupted run to append after.
    """


    def __init__(
        self,
        path: str | os.PathLike = "pressure.nc",
        pde=None,
        frame_interval: float = 1e-3,
        *,
        include: tuple[str, ...] = ("pressure", "channel_mask", "porosity", "diffusivity"),
        laplace=None,
        attrs: dict | None = None,
        pressure_dtype: str = "f8",
        pressure_rounding: float | None = None,
        resume: tuple[int, float] | None = None,
    ):
        self.frame_interval = check_positive("frame_interval", frame_interval)
        super().__init__(interrupts=self.frame_interval)
        self.path = path
        self.pde = pde
        self.include = tuple(include)
        self.laplace = laplace
        self.attrs = dict(attrs or {})
        self.pressure_dtype = pressure_dtype
        self.pressure_rounding = (None if pressure_rounding is None
                                  else check_positive("pressure_rounding", pressure_rounding))
        # (committed records, committed time): reopen the file after that record and
        # skip the interrupt at the resumed run's start, which was stored before
        self.resume = resume
        self.solver_before: dict[str, Any] = {}
        self.writer: FrameWriter | None = None
        if "laplace_pressure" in self.include and laplace is None:
            raise ValueError("`laplace_pressure` is included but no `laplace` solver was given")

    def initialize(self, field, info: InfoDict | None = None) -> float:
        if self.pde is None:
            raise ValueError("PressureStorageTracker needs the PorePressurePDE: pass `pde=`")
        cell = self.pde.cell
        specs = pressure_file_schema(self.include)
        digits = None if self.pressure_rounding is None else digits_for(self.pressure_rounding)
        for name in ("pressure", "laplace_pressure"):
            if name in specs:
                specs[name] = with_digits(specs[name], digits, self.pressure_dtype)
        attrs = {
            "title": "pore pressure of a granular packing under air injection",
            "Conventions": "CF-1.8",
            "p_in": self.pde.p_in,
            "p_in_units": "Pa",
            "p_out": self.pde.p_out,
            "p0": self.pde.p0,
            "length": cell.length,
            "width": cell.width,
            "spacing_x": cell.spacings[0],
            "spacing_y": cell.spacings[1],
            "gap": cell.gap,
            "frame_interval": self.frame_interval,
            "terms": ", ".join(self.pde.terms),
            "boundary_convention": "Dirichlet values on the x faces at x=0 and x=length; zero flux on y faces",
            **software_versions(),
            **self.attrs,
        }
        if self.resume is not None:
            self.writer = FrameWriter(self.path, mode="a", start=int(self.resume[0]))
            return super().initialize(field, info)
        self.writer = FrameWriter(
            self.path,
            {
                "x": (cell.x, "m", "distance from the inlet along the flow"),
                "y": (cell.y, "m", "distance across the cell"),
            },
            specs,
            attrs,
        )
        return super().initialize(field, info)

    def handle(self, field, t: float) -> None:
        frame_index(t, self.frame_interval)
        assert self.writer is not None
        if self.resume is not None and t <= self.resume[1] + 1e-9 * self.frame_interval:
            return
        data = {}
        if "pressure" in self.include:
            data["pressure"] = field.data
        if "channel_mask" in self.include:
            data["channel_mask"] = self.pde.channel_mask.astype(np.int8)
        if "porosity" in self.include:
            data["porosity"] = self.pde.porosity
        if "diffusivity" in self.include:
            data["diffusivity"] = self.pde.diffusivity_value
        if "laplace_pressure" in self.include:
            data["laplace_pressure"] = np.asarray(self.laplace(self.pde.channel_mask))
        self.writer.append(t, **data)

    def finalize(self, info: InfoDict | None = None) -> None:
        if self.writer is not None:
            # a resumed run reports the statistics of all its pieces, not the last one's
            solver = accumulate_solver_info(self.solver_before, (info or {}).get("solver", {}))
            extra = {f"solver_{k}": v for k, v in solver.items()
                     if isinstance(v, (int, float, str)) and k != "class"}
            extra["solver_class"] = str(solver.get("class", ""))
            self.writer.set_attrs(**extra)
            self.writer.close()
        super().finalize(info)
