"""The variables a stored file leaves to its readers: velocities and strain rates.

``dic.nc`` stores the increments ``u``, ``v`` and ``strain.nc`` the incremental
strains, each with the per-record ``interval`` between the correlated frames; the
velocities ``vx``, ``vy`` and the strain rates ``volumetric_rate``, ``shear_rate``
are those divided by it (:data:`~pde_granular.io.schema.DERIVED_VARIABLES`).
Storing them as well would repeat their source at the same precision. With plain
xarray a reader writes ``ds.u / ds.interval``; :func:`open_stored` (used by the
figures, the movie, the analyses and :func:`pde_granular.app.open_results`) adds them
under their names, lazily, so that a file opens as fast as before.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np
import xarray as xr
from xarray.backends import BackendArray
from xarray.core import indexing

from .schema import DERIVED_VARIABLES, DIC_VARIABLES, INTERVAL, STRAIN_RATE_VARIABLES

__all__ = ["add_derived", "open_stored"]

_SPECS = {**DIC_VARIABLES, **STRAIN_RATE_VARIABLES}


class _PerRecordQuotient(BackendArray):
    """``numerator[k, ...] / denominator[k]`` in float32, read on indexing only."""

    def __init__(self, numerator: xr.Variable, denominator: xr.Variable):
        self.numerator = numerator
        self.denominator = denominator
        self.shape = numerator.shape
        self.dtype = np.dtype(np.float32)

    def __getitem__(self, key):
        return indexing.explicit_indexing_adapter(
            key, self.shape, indexing.IndexingSupport.BASIC, self._read)

    def _read(self, key: tuple) -> np.ndarray:
        num = np.asarray(self.numerator[key].values, dtype=np.float32)
        den = np.asarray(self.denominator[key[0]].values, dtype=np.float32)
        if den.ndim:  # a range of records: one interval per leading index
            den = den.reshape(den.shape + (1,) * (num.ndim - 1))
        return num / den


def add_derived(ds: xr.Dataset) -> xr.Dataset:
    """``ds`` with the :data:`~pde_granular.io.schema.DERIVED_VARIABLES` it can give.

    A derived variable is added where ``ds`` has its source and ``interval`` but not
    the variable itself (files written before it was derived keep theirs). Variables
    on a dask array stay dask arrays; the others are read from the file only when
    indexed or loaded, like the stored ones.

    Parameters
    ----------
    ds : xarray.Dataset
        A dataset opened from ``dic.nc`` or ``strain.nc`` (or both merged).

    Returns
    -------
    xarray.Dataset
        A new dataset (``ds`` is not changed) with ``units``, ``long_name`` and a
        ``comment`` naming the source on every added variable.
    """
    if INTERVAL not in ds:
        return ds
    interval = ds[INTERVAL]
    added = {}
    for name, source in DERIVED_VARIABLES.items():
        if name in ds or source not in ds:
            continue
        src = ds[source]
        if src.dims[:1] != ("time",) or interval.dims != ("time",):
            continue
        spec = _SPECS[name]
        attrs = {"units": spec.units, "long_name": spec.long_name,
                 "comment": f"{source} / {INTERVAL}, computed on reading (not stored)"}
        if src.chunks is not None:
            values = (src.astype(np.float32) / interval.astype(np.float32)).data
        else:
            values = indexing.LazilyIndexedArray(
                _PerRecordQuotient(src.variable, interval.variable))
        added[name] = xr.Variable(src.dims, values, attrs)
    if not added:
        return ds
    out = ds.assign(added)
    # closing the new dataset closes the file (assign does not carry that over): a
    # writer that reopens the file afterwards (the run's final stamps) finds it free
    out.set_close(ds.close)
    return out


def open_stored(path: str | os.PathLike, **kwargs: Any) -> xr.Dataset:
    """:func:`xarray.open_dataset` of a stored file, with :func:`add_derived`.

    Parameters
    ----------
    path : str or Path
        A NetCDF file of a run (any of them; only ``dic.nc`` and ``strain.nc`` have
        derived variables).
    **kwargs
        Passed to :func:`xarray.open_dataset` (e.g. ``chunks``).
    """
    return add_derived(xr.open_dataset(path, **kwargs))
