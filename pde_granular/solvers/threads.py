"""How many numba threads a compiled loop should use, from the cores that are free.

The stencil sweeps of the pressure solver, py-pde's evolution rate on large grids and
the DIC's subset loop are numba ``prange`` loops. A parallel region ends in a barrier:
the region is only done when the slowest thread is. On a core that another process
also wants, a thread can be descheduled for a whole time slice (milliseconds), so a
region that takes 50–200 µs on free cores can take milliseconds; on the shared
2-core machine two threads were measured 11–19 times slower than one for the rate
and the sweeps while the load was 13–18, and from 0.8 to 1.4 times the serial time
for the DIC (``benchmarks/threads_under_load.py``). Losing the
parallel gain (below 2× on two cores) costs far less than that, so the rule below
leans to one thread.

The choice (:func:`choose_threads`):

1. **Cores we may use**: the affinity mask (``os.sched_getaffinity``: containers,
   ``taskset``, batch schedulers restrict it), capped by numba's thread pool
   (``NUMBA_NUM_THREADS``, the user's explicit limit).
2. **Load of the others**, the larger of two estimates:

   * now: the runnable tasks of the whole system (``/proc/loadavg``, 4th field)
     minus this process's own running threads (``/proc/self/task/*/stat``). It sees
     a load that has just started, which the averages below see only after a minute;
   * recent: the 1-minute load average minus this process's own share of it, the
     CPU time it used per second of wall time, averaged with the same 1-minute
     exponential window. It sees loads that come in bursts shorter than the instant
     of the first estimate (compilers, test runs).

   A calibration at first use (time one region on 1 and on n threads) was rejected:
   it measures the load of one moment, costs milliseconds per call, and is itself
   disturbed by the noise it would have to resolve.
3. **Threads** = free cores (cores − others) rounded half down, between 1 and the
   cores: on two cores two threads only while the others use less than half a core.

The result is kept for :data:`REFRESH_SECONDS` so that a per-frame call costs a
dictionary look-up, not file reads.
"""

from __future__ import annotations

import math
import os
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import numba as nb
import numpy as np

__all__ = [
    "available_cores",
    "others_load",
    "threads_for_load",
    "choose_threads",
    "thread_budget",
    "update_budget",
    "use_threads",
    "REFRESH_SECONDS",
]

#: seconds a thread choice is reused before the load is read again
REFRESH_SECONDS = 0.25
#: time constant of the kernel's 1-minute load average [s]
_LOAD_WINDOW = 60.0

#: live thread count read by address by the compiled rate kernels of
#: :mod:`pde_granular.pdes._kernels` (one process-wide budget: the free cores are too)
thread_budget = np.ones(1, dtype=np.int64)

_cache: dict[str, float] = {}
_own = {"t": time.monotonic(), "cpu": time.process_time(), "share": math.nan}


def available_cores() -> int:
    """Cores this process may run on: the affinity mask, capped by numba's pool."""
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux: all logical CPUs
        cores = os.cpu_count() or 1
    return max(1, min(cores, int(nb.config.NUMBA_NUM_THREADS)))


def _running_now() -> tuple[int, int] | None:
    """(runnable tasks of the system, running threads of this process), or None."""
    try:
        fields = Path("/proc/loadavg").read_text().split()
        system = int(fields[3].split("/")[0])
        own = 0
        for stat in Path("/proc/self/task").glob("*/stat"):
            try:
                text = stat.read_text()
            except OSError:  # the thread ended while we looked
                continue
            # the state follows the command name, which is in parentheses
            if text[text.rfind(")") + 2] == "R":
                own += 1
    except (OSError, IndexError, ValueError):
        return None
    return system, own


def _own_share(now: float, cpu: float) -> float:
    """This process's CPU use [cores], averaged like the 1-minute load average."""
    dt = now - _own["t"]
    if dt <= 0:
        return 0.0 if math.isnan(_own["share"]) else _own["share"]
    rate = max(0.0, (cpu - _own["cpu"]) / dt)
    if math.isnan(_own["share"]):
        share = rate  # first call: the average since the module was imported
    else:
        weight = 1.0 - math.exp(-dt / _LOAD_WINDOW)
        share = _own["share"] + weight * (rate - _own["share"])
    _own.update(t=now, cpu=cpu, share=share)
    return share


def others_load(
    load_1min: float | None = None,
    running: tuple[int, int] | None = None,
    own_share: float | None = None,
) -> float:
    """Cores that other processes keep busy, the larger of the instant and recent load.

    Parameters
    ----------
    load_1min : float, optional
        1-minute load average [runnable tasks]; default ``os.getloadavg()[0]``.
    running : (int, int), optional
        Runnable tasks of the system now and running threads of this process now;
        default from ``/proc`` (ignored where ``/proc`` does not exist).
    own_share : float, optional
        This process's average CPU use [cores] over the load average's window;
        default from ``time.process_time`` between calls.

    Returns
    -------
    float
        Estimated load of the other processes [cores], at least 0.
    """
    if load_1min is None:
        try:
            load_1min = os.getloadavg()[0]
        except OSError:
            load_1min = 0.0
    if running is None:
        running = _running_now()
    if own_share is None:
        own_share = _own_share(time.monotonic(), time.process_time())
    recent = load_1min - own_share
    instant = 0.0 if running is None else running[0] - running[1]
    return max(0.0, recent, instant)


def threads_for_load(cores: int, others: float) -> int:
    """Threads for ``cores`` usable cores of which ``others`` are busy elsewhere.

    ``cores − others`` rounded half down, between 1 and ``cores``: a thread is added
    only for a core that is at least half free.
    """
    free = cores - max(0.0, others)
    return int(min(cores, max(1, math.ceil(free - 0.5))))


def choose_threads(work: int = 1 << 30, *, min_work: int = 20_000) -> int:
    """Numba threads for a parallel loop over ``work`` items on this machine now.

    Parameters
    ----------
    work : int
        Items of the loop (cells of a stencil sweep, subsets of a DIC batch).
    min_work : int
        Below this many items thread start-up costs more than the loop: one thread.
    Returns
    -------
    int
        Between 1 and :func:`available_cores`; see the module description.
    """
    if work < min_work:
        return 1
    now = time.monotonic()
    if now - _cache.get("t", -math.inf) > REFRESH_SECONDS:
        cores = available_cores()
        _cache.update(t=now, n=threads_for_load(cores, others_load()) if cores > 1 else 1)
    return int(_cache["n"])


def update_budget(work: int, *, min_work: int = 20_000) -> int:
    """Set :data:`thread_budget` from :func:`choose_threads` and return it."""
    thread_budget[0] = choose_threads(work, min_work=min_work)
    return int(thread_budget[0])


@contextmanager
def use_threads(n: int) -> Iterator[int]:
    """Run the block with ``n`` numba threads (capped to the pool), then restore."""
    before = nb.get_num_threads()
    n = max(1, min(int(n), int(nb.config.NUMBA_NUM_THREADS)))
    nb.set_num_threads(n)
    try:
        yield n
    finally:
        nb.set_num_threads(before)
