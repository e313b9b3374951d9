"""Append-per-frame NetCDF writer shared by all trackers that store results.

A long run cannot hold thousands of 350 × 160 fields (or 1024 × 1024 DIC maps) in
memory, so each tracker appends one record along an unlimited ``time`` dimension and
flushes the file after every frame: a run that dies keeps every frame it had
finished, and the file opens with :func:`xarray.open_dataset` at any moment.

Crash safety, as measured (``tests/io/test_netcdf_writer.py``, slow test
``test_sigkill_survival_statistics``): a process appending 350 × 160 records (f8 and
i1, zlib-compressed in NETCDF4) with a flush after each was killed with SIGKILL at
random moments, 100 times per format; all 100 NETCDF4 (HDF5) files opened with
xarray and held every record whose append had returned, and so did all 100 files of
the classic 64-bit-data format. HDF5 is therefore kept as the default for its
compression. What a kill *can* leave is one half-written record after the
last flushed one; its index is recorded nowhere but in the run checkpoint
(:mod:`pde_granular.io.checkpoint`), which is why a resumed writer is reopened with
``start=`` and overwrites such records instead of trusting the file's length. A
power cut needs ``durable=True`` as well (an ``fsync`` after each frame), since a
flush only hands the data to the operating system.
"""

from __future__ import annotations

import errno
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import netCDF4
import numpy as np

__all__ = ["VariableSpec", "FrameWriter", "FORMATS"]

#: NetCDF formats the writer can create; the classic ones store no compression.
FORMATS = ("NETCDF4", "NETCDF3_64BIT_DATA", "NETCDF3_64BIT_OFFSET")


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
    least_significant_digit : int, optional
        Keep this many decimal digits after the point (in the variable's units) and
        round the rest away before compression (netCDF4's quantisation): the stored
        value is within ``0.5 · 10**-least_significant_digit`` of the computed one.
        Chosen per variable far below its own error budget (see the README's table of
        stored files); None stores every bit.
    """

    dims: tuple[str, ...]
    units: str
    long_name: str
    dtype: str = "f8"
    attrs: Mapping[str, Any] = field(default_factory=dict)
    least_significant_digit: int | None = None


def _clean_attr(value: Any) -> Any:
    """NetCDF attributes accept numbers, strings and 1-D numeric arrays only."""
    if isinstance(value, (bool, np.bool_)):
        return int(value)
    if isinstance(value, (int, float, str, np.integer, np.floating)):
        return value
    if isinstance(value, np.ndarray) and value.dtype.kind in "iuf":
        return value
    if isinstance(value, (list, tuple, np.ndarray)) and all(
        isinstance(v, (int, float, np.integer, np.floating)) for v in np.ravel(value)
    ):
        return np.asarray(value)
    return str(value)


_RESERVED = {"_FillValue", "units", "long_name", "_Netcdf4Dimid", "_Netcdf4Coordinates",
             "least_significant_digit"}


#: the metadata conventions every stored file follows
CONVENTIONS = "CF-1.8"


def history_entry() -> str:
    """A CF ``history`` entry naming the package version that wrote the file.

    No time stamp: a resumed run must write the same file as an uninterrupted one
    (the manifest records when a run started and finished).
    """
    from importlib.metadata import PackageNotFoundError, version

    try:
        ours = version("pde-granular")
    except PackageNotFoundError:  # run from a source tree that is not installed
        ours = "unknown"
    return f"written by pde-granular {ours}"


def write_dataset(ds, path: str | os.PathLike, *, attrs: Mapping[str, Any] | None = None) -> Path:
    """Write a whole ``xarray.Dataset`` the way every file of the package is written.

    CF metadata (``Conventions``, ``history``, ``attrs``), no ``_FillValue`` on
    coordinates (CF §2.5.1), 64-bit integers stored as 32-bit (CF §2.2), and zlib
    compression with byte shuffling for the data variables.
    """
    path = Path(path)
    ds = ds.copy()
    ds.attrs.update({"Conventions": CONVENTIONS, "history": history_entry(), **(attrs or {})})
    encoding: dict[str, dict[str, Any]] = {}
    for name, var in ds.variables.items():
        if var.dtype == np.int64:
            ds[name] = var.astype(np.int32)
        if name in ds.coords:
            encoding[name] = {"_FillValue": None}
        elif ds[name].ndim:
            encoding[name] = {"zlib": True, "complevel": 1, "shuffle": True}
    ds.to_netcdf(path, encoding=encoding)
    return path


def stamp_files(paths, attrs: Mapping[str, Any]) -> None:
    """Add global attributes (the scene, package versions) to finished NetCDF files,
    keeping every attribute a file already has."""
    for path in paths:
        with netCDF4.Dataset(path, "a") as ds:
            have = set(ds.ncattrs())
            for key, value in attrs.items():
                if key not in have:
                    ds.setncattr(key, _clean_attr(value))


def _reason(err: BaseException) -> str:
    """The cause of an error without a repeated ``[Errno n]`` prefix."""
    if isinstance(err, OSError) and err.strerror:
        return err.strerror + (f": {err.filename}" if err.filename else "")
    return str(err)


def _spec_from_file(var: netCDF4.Variable) -> VariableSpec:
    attrs = {k: var.getncattr(k) for k in var.ncattrs() if k not in _RESERVED}
    lsd = getattr(var, "least_significant_digit", None)
    return VariableSpec(
        tuple(var.dimensions),
        str(getattr(var, "units", "")),
        str(getattr(var, "long_name", "")),
        var.dtype.str[1:],
        attrs,
        None if lsd is None else int(lsd),
    )


class FrameWriter:
    """Write coordinates once, then append frame records with a flush after each.

    Parameters
    ----------
    path : str or Path
        Output file; an existing file is replaced unless ``mode="a"``.
    coords : mapping
        ``name -> (values, units, long_name)`` of the static coordinates (not time).
        Ignored when an existing file is reopened.
    variables : mapping
        ``name -> VariableSpec`` of all variables. When an existing file is reopened
        the schema is read from it; names given here must then exist in the file
        with the same dimensions.
    attrs : mapping
        Global attributes (run parameters); non-scalar values are stored as text.
        When reopening, they are added to (or update) the file's attributes.
    mode : {"w", "a"}
        ``"a"`` reopens an existing file and appends after its last frame, or after
        record ``start`` if given (a missing file is created as with ``"w"``).
    compress : bool
        zlib compression of record variables (NETCDF4 format only).
    complevel : int
        zlib level, 1 (default: fastest, for files written inside a run's loop) to 9;
        level 6 stores the default run's truth 7 % smaller at twice the write time
        (measured: 13.6 s against 6.7 s for its 120 records on a loaded machine),
        which its forward model, at about a second per frame, can afford.
    format : str
        One of :data:`FORMATS`; ``"NETCDF4"`` (HDF5) by default.
    start : int, optional
        With ``mode="a"``: the number of records to keep. Appending continues at
        this index, overwriting any later records (those of a frame that was written
        but never committed by the run checkpoint).
    durable : bool
        ``fsync`` the file after each frame, so that committed frames survive a
        power cut too, not only a killed process (costs a disk round trip).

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
    >>> w = FrameWriter(path, mode="a")     # resume: the schema comes from the file
    >>> w.append(1e-3, pressure=np.full(3, 2.0))
    1
    >>> w.close()
    """

    def __init__(
        self,
        path: str | os.PathLike,
        coords: Mapping[str, tuple[np.ndarray, str, str]] | None = None,
        variables: Mapping[str, VariableSpec] | None = None,
        attrs: Mapping[str, Any] | None = None,
        *,
        mode: str = "w",
        compress: bool = True,
        complevel: int = 1,
        format: str = "NETCDF4",
        start: int | None = None,
        durable: bool = False,
    ):
        self.path = Path(path)
        self.durable = bool(durable)
        self._shapes: dict[str, tuple[int, ...]] = {}
        if mode not in ("w", "a"):
            raise ValueError(f"`mode` must be 'w' or 'a', got {mode!r}")
        if format not in FORMATS:
            raise ValueError(f"`format` must be one of {FORMATS}, got {format!r}")
        if start is not None and mode != "a":
            raise ValueError(f"`start` only applies to mode='a', got mode={mode!r}")
        if mode == "a" and self.path.exists():
            self._reopen(variables or {}, attrs or {}, start)
            return
        if variables is None or coords is None:
            raise ValueError(
                f"creating {self.path} needs `coords` and `variables`; only an existing "
                "file can be reopened without them (mode='a')"
            )
        if int(complevel) != complevel or not 1 <= complevel <= 9:
            raise ValueError(f"`complevel` must be a whole number from 1 to 9, got {complevel!r}")
        self.variables = dict(variables)
        self._create(coords, attrs or {}, compress, format, int(complevel))

    # -- opening -------------------------------------------------------------------

    def _create(self, coords, attrs, compress: bool, format: str, complevel: int = 1) -> None:
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._ds = netCDF4.Dataset(self.path, "w", format=format)
        except (PermissionError, OSError) as err:
            raise OSError(
                getattr(err, "errno", None) or errno.EIO,
                f"cannot create the output file {self.path}: {_reason(err)}; choose a writable "
                "output directory",
            ) from err
        ds = self._ds
        ds.setncattr("Conventions", CONVENTIONS)
        ds.setncattr("history", history_entry())
        ds.createDimension("time", None)
        tvar = ds.createVariable("time", "f8", ("time",))
        tvar.units = "s"
        tvar.long_name = "time since the start of injection"
        for name, (values, units, long_name) in coords.items():
            values = np.asarray(values)
            if values.dtype == np.int64:
                values = values.astype(np.int32)  # CF §2.2 knows no 64-bit integers
            ds.createDimension(name, values.size)
            var = ds.createVariable(name, values.dtype.str[1:], (name,))
            var[:] = values
            var.units = units
            var.long_name = long_name
        compress = compress and format == "NETCDF4"
        for name, spec in self.variables.items():
            for dim in spec.dims:
                if dim not in ds.dimensions:
                    raise ValueError(
                        f"variable `{name}` uses dimension `{dim}`, which is neither "
                        f"`time` nor one of the coordinates {list(coords)}"
                    )
            chunks = None
            if format == "NETCDF4" and spec.dims and spec.dims[0] == "time":
                # one record per chunk: appending a frame never rewrites an older chunk
                chunks = [1] + [len(ds.dimensions[d]) for d in spec.dims[1:]]
            var = ds.createVariable(
                name,
                spec.dtype,
                spec.dims,
                # static fields too (written once, so never rewritten): the truth's two
                # threshold maps are 0.1 MB smaller
                zlib=compress and bool(spec.dims),
                complevel=complevel,
                shuffle=True,
                chunksizes=chunks,
                fill_value=np.nan if spec.dtype.startswith("f") else None,
                least_significant_digit=spec.least_significant_digit,
            )
            var.units = spec.units
            var.long_name = spec.long_name
            for key, value in spec.attrs.items():
                var.setncattr(key, _clean_attr(value))
        for key, value in attrs.items():
            ds.setncattr(key, _clean_attr(value))
        self._sync()
        self.n_frames = 0

    def _reopen(self, variables: Mapping[str, VariableSpec], attrs, start: int | None) -> None:
        try:
            self._ds = netCDF4.Dataset(self.path, "a")
        except OSError as err:
            raise OSError(
                getattr(err, "errno", None) or errno.EIO,
                f"cannot reopen {self.path} for appending: {_reason(err)}",
            ) from err
        ds = self._ds
        if "time" not in ds.dimensions or not ds.dimensions["time"].isunlimited():
            ds.close()
            raise ValueError(f"{self.path} has no unlimited `time` dimension; it was not written by FrameWriter")
        coords = set(ds.dimensions)
        self.variables = {
            name: _spec_from_file(var) for name, var in ds.variables.items() if name not in coords
        }
        for name, spec in variables.items():
            if name not in self.variables or self.variables[name].dims != tuple(spec.dims):
                found = self.variables[name].dims if name in self.variables else "nothing"
                ds.close()
                raise ValueError(
                    f"cannot append to {self.path}: variable `{name}` should have dims "
                    f"{tuple(spec.dims)}, the file has {found}"
                )
        n_file = len(ds.dimensions["time"])
        if start is None:
            start = n_file
        if not isinstance(start, (int, np.integer)) or not 0 <= start <= n_file:
            ds.close()
            raise ValueError(
                f"`start` must be a record count between 0 and the {n_file} records of "
                f"{self.path}, got {start!r}"
            )
        self.n_frames = int(start)
        for key, value in attrs.items():
            ds.setncattr(key, _clean_attr(value))
        self._sync()

    # -- writing -------------------------------------------------------------------

    def _sync(self) -> None:
        self._ds.sync()
        if self.durable:
            fd = os.open(self.path, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)

    def _record_shape(self, name: str) -> tuple[int, ...]:
        if name not in self._shapes:
            self._shapes[name] = tuple(
                len(self._ds.dimensions[d]) for d in self.variables[name].dims[1:])
        return self._shapes[name]

    def write_static(self, **data: np.ndarray) -> None:
        """Write variables that have no time dimension."""
        for name in data:
            if name not in self.variables or (self.variables[name].dims[:1] == ("time",)):
                raise KeyError(
                    f"`{name}` is not a static (time-independent) variable of {self.path}"
                )
        for name, values in data.items():
            self._ds.variables[name][...] = np.asarray(values)
        self._sync()

    def write_series(self, **data: np.ndarray) -> None:
        """Overwrite whole per-frame variables of the frames written so far.

        For quantities known only once all frames are in (a front speed from
        differences of the stored front positions); ``values`` has one entry per
        committed frame.
        """
        for name, values in data.items():
            if name not in self.variables or self.variables[name].dims[:1] != ("time",):
                raise KeyError(f"`{name}` is not a per-frame variable of {self.path}")
            values = np.asarray(values)
            if len(values) != self.n_frames:
                raise ValueError(
                    f"`{name}` needs one value per committed frame ({self.n_frames}), "
                    f"got {len(values)}")
            self._ds.variables[name][: self.n_frames, ...] = values
        self._sync()

    def _write_record(self, k: int, time: float, data: Mapping[str, np.ndarray]) -> None:
        # data first and time last: a reader of a half-written record sees either no
        # time for it or NaN data, never a valid time over fill values of a lost frame
        for name, values in data.items():
            self._ds.variables[name][k, ...] = values
        self._ds.variables["time"][k] = time
        self._sync()

    def append(self, time: float, **data: Any) -> int:
        """Append one frame at ``time`` [s] and flush it to disk; returns its index.

        Variables of the schema that are missing from ``data`` stay at their fill
        value (NaN) for this frame. Raises :class:`OSError` (with the errno of the
        cause, e.g. ``ENOSPC`` for a full disk) when the record cannot be written;
        the records written before stay intact and the writer's frame count does not
        advance, so the same frame may be appended again.
        """
        if not self._ds.isopen():
            raise ValueError(f"the writer of {self.path} is closed; reopen it with mode='a'")
        unknown = set(data) - set(self.variables)
        if unknown:
            raise KeyError(
                f"unknown variables {sorted(unknown)}; the file schema has "
                f"{sorted(self.variables)}"
            )
        arrays = {}
        for name, values in data.items():
            if self.variables[name].dims[:1] != ("time",):
                raise KeyError(f"`{name}` has no time dimension; write it with write_static()")
            arr = np.asarray(values)
            expected = self._record_shape(name)
            if arr.shape != expected:
                raise ValueError(
                    f"`{name}` must have shape {expected} (dims "
                    f"{self.variables[name].dims[1:]}) for one frame, got {arr.shape}"
                )
            arrays[name] = arr
        try:
            t = float(time)
        except (TypeError, ValueError):
            raise TypeError(f"`time` must be a number [s], got {time!r}") from None
        if not np.isfinite(t):
            raise ValueError(f"`time` must be finite, got {t}")
        k = self.n_frames
        try:
            self._write_record(k, t, arrays)
        except (OSError, RuntimeError) as err:
            code = getattr(err, "errno", None) or errno.EIO
            raise OSError(
                code,
                f"could not append frame {k} (t = {t:g} s) to {self.path}: {_reason(err)}; the "
                f"{k} frame(s) written before are intact",
            ) from err
        self.n_frames = k + 1
        return k

    def set_attrs(self, **attrs: Any) -> None:
        """Add or update global attributes (e.g. results known only at the end)."""
        for key, value in attrs.items():
            self._ds.setncattr(key, _clean_attr(value))
        self._sync()

    def close(self) -> None:
        """Flush and close the file (safe to call twice)."""
        if self._ds.isopen():
            self._ds.close()

    def __enter__(self) -> FrameWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
