"""Append-per-frame NetCDF writer shared by all trackers that store results.

A long run cannot hold thousands of 350 × 160 fields (or 1024 × 1024 DIC maps) in
memory, so each tracker appends one record along an unlimited ``time`` dimension and
flushes the file to disk after every frame: a run that dies keeps every frame it had
finished, and the file opens with :func:`xarray.open_dataset` at any moment.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import netCDF4
import numpy as np

__all__ = ["VariableSpec", "FrameWriter"]


@dataclass(frozen=True)
class VariableSpec:
    """Schema of one stored variable.

    Parameters
    ----------
    dims : tuple of str
        Dimensions; a leading ``"time"`` makes it a per-frame record variable.
    units : str
        UDUNITS-style units (``"Pa"``, ``"m"``, ``"m2 s-1"``, ``"1"`` for ratios).
    long_name : str
        Human-readable description.
    dtype : str
        NetCDF storage type (``"f8"``, ``"f4"``, ``"i1"``, ...).
    attrs : dict
        Further attributes (e.g. ``flag_meanings``).
    """

    dims: tuple[str, ...]
    units: str
    long_name: str
    dtype: str = "f8"
    attrs: Mapping[str, Any] = field(default_factory=dict)


def _clean_attr(value: Any) -> Any:
    """NetCDF attributes accept numbers, strings and 1-D numeric arrays only."""
    if isinstance(value, (bool, np.bool_)):
        return int(value)
    if isinstance(value, (int, float, str, np.integer, np.floating)):
        return value
    if isinstance(value, (list, tuple, np.ndarray)) and all(
        isinstance(v, (int, float, np.integer, np.floating)) for v in np.ravel(value)
    ):
        return np.asarray(value)
    return str(value)


class FrameWriter:
    """Write coordinates once, then append frame records with a flush after each.

    Parameters
    ----------
    path : str or Path
        Output file; an existing file is replaced unless ``mode="a"``.
    coords : mapping
        ``name -> (values, units, long_name)`` of the static coordinates (not time).
    variables : mapping
        ``name -> VariableSpec`` of all variables.
    attrs : mapping
        Global attributes (run parameters); non-scalar values are stored as text.
    mode : {"w", "a"}
        ``"a"`` reopens an existing file and appends after its last frame.
    compress : bool
        zlib level-1 compression of record variables (NetCDF-4/HDF5 format).

    Examples
    --------
    >>> import numpy as np, tempfile, os, xarray as xr
    >>> path = os.path.join(tempfile.mkdtemp(), "demo.nc")
    >>> w = FrameWriter(path, {"x": (np.arange(3.0), "m", "depth")},
    ...                 {"pressure": VariableSpec(("time", "x"), "Pa", "pressure")})
    >>> w.append(0.0, pressure=np.ones(3))
    0
    >>> w.close()
    >>> float(xr.open_dataset(path)["pressure"].sum())
    3.0
    """

    def __init__(
        self,
        path: str | os.PathLike,
        coords: Mapping[str, tuple[np.ndarray, str, str]],
        variables: Mapping[str, VariableSpec],
        attrs: Mapping[str, Any] | None = None,
        *,
        mode: str = "w",
        compress: bool = True,
    ):
        self.path = Path(path)
        self.variables = dict(variables)
        if mode not in ("w", "a"):
            raise ValueError(f"`mode` must be 'w' or 'a', got {mode!r}")
        if mode == "a" and self.path.exists():
            self._ds = netCDF4.Dataset(self.path, "a")
            self.n_frames = len(self._ds.dimensions["time"])
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._ds = netCDF4.Dataset(self.path, "w", format="NETCDF4")
        except (PermissionError, OSError) as err:
            raise OSError(
                f"cannot create the output file {self.path}: {err}; choose a writable "
                "output directory"
            ) from err
        ds = self._ds
        ds.createDimension("time", None)
        tvar = ds.createVariable("time", "f8", ("time",))
        tvar.units = "s"
        tvar.long_name = "time since the start of injection"
        for name, (values, units, long_name) in coords.items():
            values = np.asarray(values)
            ds.createDimension(name, values.size)
            var = ds.createVariable(name, values.dtype.str[1:], (name,))
            var[:] = values
            var.units = units
            var.long_name = long_name
        for name, spec in self.variables.items():
            for dim in spec.dims:
                if dim not in ds.dimensions:
                    raise ValueError(
                        f"variable `{name}` uses dimension `{dim}`, which is neither "
                        f"`time` nor one of the coordinates {list(coords)}"
                    )
            chunks = None
            if spec.dims and spec.dims[0] == "time":
                chunks = [1] + [len(ds.dimensions[d]) for d in spec.dims[1:]]
            var = ds.createVariable(
                name,
                spec.dtype,
                spec.dims,
                zlib=compress and chunks is not None,
                complevel=1,
                chunksizes=chunks,
                fill_value=np.nan if spec.dtype.startswith("f") else None,
            )
            var.units = spec.units
            var.long_name = spec.long_name
            for key, value in spec.attrs.items():
                var.setncattr(key, _clean_attr(value))
        for key, value in (attrs or {}).items():
            ds.setncattr(key, _clean_attr(value))
        ds.sync()
        self.n_frames = 0

    def write_static(self, **data: np.ndarray) -> None:
        """Write variables that have no time dimension."""
        for name, values in data.items():
            self._ds.variables[name][...] = np.asarray(values)
        self._ds.sync()

    def append(self, time: float, **data: Any) -> int:
        """Append one frame at ``time`` [s] and flush it to disk; returns its index.

        Variables of the schema that are missing from ``data`` stay at their fill
        value (NaN) for this frame.
        """
        unknown = set(data) - set(self.variables)
        if unknown:
            raise KeyError(
                f"unknown variables {sorted(unknown)}; the file schema has "
                f"{sorted(self.variables)}"
            )
        k = self.n_frames
        self._ds.variables["time"][k] = float(time)
        for name, values in data.items():
            self._ds.variables[name][k, ...] = np.asarray(values)
        self._ds.sync()
        self.n_frames = k + 1
        return k

    def set_attrs(self, **attrs: Any) -> None:
        """Add or update global attributes (e.g. results known only at the end)."""
        for key, value in attrs.items():
            self._ds.setncattr(key, _clean_attr(value))
        self._ds.sync()

    def close(self) -> None:
        """Flush and close the file (safe to call twice)."""
        if self._ds.isopen():
            self._ds.close()

    def __enter__(self) -> FrameWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
