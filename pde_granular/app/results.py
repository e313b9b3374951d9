"""Open the stored results of a run or a sweep directory with xarray (lazily with dask)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from ..io.checkpoint import MANIFEST_NAME, read_manifest
from ..io.derived import open_stored
from .sweep import SWEEP_FILE

__all__ = ["open_results"]


def open_results(
    directory: str | os.PathLike,
    name: str | None = None,
    *,
    chunks: Any = None,
) -> Any:
    """Open the stored results of a run or sweep directory with xarray.

    Parameters
    ----------
    directory : path
        A run directory (``results.nc``, ``dic.nc``, ... and usually a manifest) or a
        sweep directory (``sweep.json``).
    name : str, optional
        File to open; default ``results.nc`` if present, else the only NetCDF file
        listed in the manifest.
    chunks : optional
        Passed to :func:`xarray.open_dataset`; any value other than ``None`` gives
        dask-backed variables (needs dask), e.g. ``{"time": 50}``.

    Returns
    -------
    xarray.Dataset
        For a run that did not finish, only its committed records (attribute
        ``run_status`` says which state the run is in). For a sweep, the complete
        members concatenated along a new ``run`` dimension with one coordinate per
        swept parameter.
    """
    import xarray as xr

    directory = Path(directory)
    if not directory.is_dir():
        raise FileNotFoundError(f"results directory {directory} does not exist")
    if chunks is not None:
        try:
            import dask  # noqa: F401
        except ImportError as err:
            raise ImportError(f"`chunks` needs dask for lazy arrays ({err}); install dask or "
                              "pass chunks=None") from err
    if (directory / SWEEP_FILE).is_file():
        return _open_sweep(directory, name, chunks)
    manifest = None
    if (directory / MANIFEST_NAME).is_file():
        manifest = read_manifest(directory)
    if name is None:
        if (directory / "results.nc").is_file():
            name = "results.nc"
        elif manifest and len(manifest.get("files", {})) == 1:
            name = next(iter(manifest["files"]))
        else:
            found = sorted(p.name for p in directory.glob("*.nc"))
            if len(found) != 1:
                raise ValueError(f"{directory} holds the NetCDF files {found}; choose one with `name`")
            name = found[0]
    path = directory / name
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist")
    ds = open_stored(path, chunks=chunks)
    if manifest is not None:
        ds.attrs["run_status"] = manifest.get("status", "unknown")
        if manifest.get("status") != "complete":
            from ..io.checkpoint import committed_records

            n = committed_records(directory).get(name)
            if n is not None and n < ds.sizes["time"]:
                ds = ds.isel(time=slice(0, n))
    return ds


def _open_sweep(directory: Path, name: str | None, chunks: Any) -> Any:
    import xarray as xr

    record = json.loads((directory / SWEEP_FILE).read_text())
    members = [r for r in record["runs"] if r["status"] == "complete"]
    if not members:
        raise ValueError(f"the sweep in {directory} has no complete run yet")
    datasets = [open_results(directory / r["output"], name, chunks=chunks) for r in members]
    combined = xr.concat(datasets, dim="run", combine_attrs="drop_conflicts",
                         data_vars="all", coords="minimal", compat="override", join="outer")
    combined = combined.assign_coords(run=[r["index"] for r in members])
    for key in record["parameters"]:
        combined = combined.assign_coords({key: ("run", [r["overrides"][key] for r in members])})
    return combined
