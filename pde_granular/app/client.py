"""Dask clients for the app's jobs: none (serial), a local cluster, or a scheduler address.

``scheduler`` is ``None`` (serial, in this process, Dask not needed), ``"local"`` (a
:class:`distributed.LocalCluster` of single-threaded worker processes, closed at the
end), an address such as ``"tcp://10.0.0.5:8786"``, or a ``distributed.Client``.
Dask is imported only when a scheduler is asked for.
"""

from __future__ import annotations

import contextlib
import os
import sys
from typing import Any, Iterator

__all__ = ["FrameError", "get_client"]

_INSTALL_HINT = (
    "install it with `pip install \"dask[distributed]\"`, or pass scheduler=None to run "
    "serially in this process"
)


class FrameError(ValueError):
    """A frame of the film could not be read or used; the message names it."""


def import_distributed():
    try:
        import distributed
    except ImportError as err:
        raise ImportError(f"a Dask scheduler was requested but dask.distributed is not "
                          f"installed ({err}); {_INSTALL_HINT}") from err
    return distributed


@contextlib.contextmanager
def get_client(scheduler: Any = None, n_workers: int | None = None) -> Iterator[Any]:
    """A ``distributed.Client`` for ``scheduler``, or ``None`` for serial work.

    Parameters
    ----------
    scheduler : None, "local", str or distributed.Client
        ``None``: no Dask. ``"local"``: start a ``LocalCluster`` of ``n_workers``
        single-threaded processes (default: one per core) and close it on exit. Any
        other string: the address of a running scheduler. A ``Client``: used as is
        and left open.
    n_workers : int, optional
        Workers of the local cluster.
    """
    if scheduler is None:
        yield None
        return
    if not isinstance(scheduler, str):
        distributed = sys.modules.get("distributed")
        if distributed is not None and isinstance(scheduler, distributed.Client):
            yield scheduler
            return
        raise TypeError(
            "`scheduler` must be None, 'local', a scheduler address string or a "
            f"distributed.Client, got {type(scheduler).__name__}"
        )
    distributed = import_distributed()
    if scheduler == "local":
        n = (os.cpu_count() or 1) if n_workers is None else int(n_workers)
        if n < 1:
            raise ValueError(f"`n_workers` must be at least 1, got {n_workers!r}")
        # one thread per worker process: the DIC kernels are numba code that holds
        # the GIL-free threads of its own, and processes keep them from competing
        cluster = distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                           dashboard_address=":0")
        client = distributed.Client(cluster)
        try:
            yield client
        finally:
            client.close()
            cluster.close()
        return
    if not scheduler.strip():
        raise ValueError("`scheduler` must not be an empty string; use None for serial work")
    try:
        client = distributed.Client(scheduler, timeout="10s")
    except OSError as err:
        raise OSError(f"cannot reach the Dask scheduler at {scheduler!r}: {err}") from err
    try:
        yield client
    finally:
        client.close()
