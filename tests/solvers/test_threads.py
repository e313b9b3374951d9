"""The thread choice of the compiled loops: its logic with mocked affinity and load.

Wall times are not asserted here (they depend on the machine's load); the benchmark
``benchmarks/threads_under_load.py`` measures them. These tests pin down which count
the rule picks for a given affinity mask, numba pool, load average and run queue.
"""

from __future__ import annotations

import numba as nb
import numpy as np
import pytest

from pde_granular import HeleShawCell, PorePressurePDE
from pde_granular.solvers import threads


@pytest.fixture(autouse=True)
def fresh_cache(monkeypatch):
    """Every test reads the (mocked) load instead of a cached choice."""
    monkeypatch.setattr(threads, "_cache", {})


def mock_machine(monkeypatch, *, affinity, pool, load, running=(1, 1), own=0.0):
    monkeypatch.setattr(threads.os, "sched_getaffinity", lambda pid: set(range(affinity)))
    monkeypatch.setattr(threads.nb.config, "NUMBA_NUM_THREADS", pool)
    monkeypatch.setattr(threads.os, "getloadavg", lambda: (load, load, load))
    monkeypatch.setattr(threads, "_running_now", lambda: running)
    monkeypatch.setattr(threads, "_own_share", lambda now, cpu: own)


@pytest.mark.parametrize(
    "cores, others, expected",
    [
        (2, 0.0, 2),
        (2, 0.49, 2),
        (2, 0.5, 1),  # half a core busy elsewhere: no second thread
        (2, 0.51, 1),
        (2, 7.0, 1),
        (8, 0.0, 8),
        (8, 2.4, 6),  # 5.6 free cores, rounded half down
        (8, 2.6, 5),
        (8, 100.0, 1),
        (1, 0.0, 1),
        (4, -3.0, 4),  # a negative estimate counts as an idle machine
    ],
)
def test_threads_for_load(cores, others, expected):
    assert threads.threads_for_load(cores, others) == expected


def test_others_load_takes_the_larger_of_instant_and_recent():
    # recent: load 3.2 of which this process used 1.2 cores -> 2.0 elsewhere
    assert threads.others_load(3.2, (2, 1), 1.2) == pytest.approx(2.0)
    # a load that started a moment ago: the average has not seen it yet
    assert threads.others_load(0.1, (4, 1), 0.0) == pytest.approx(3.0)
    # this process's own running threads are not load of the others
    assert threads.others_load(0.0, (3, 3), 0.0) == 0.0


def test_without_proc_only_the_average_counts(monkeypatch):
    monkeypatch.setattr(threads, "_running_now", lambda: None)
    assert threads.others_load(2.5, None, 1.0) == pytest.approx(1.5)
    assert threads.others_load(0.3, None, 1.0) == 0.0  # never below zero


def test_idle_machine_uses_all_allowed_cores(monkeypatch):
    mock_machine(monkeypatch, affinity=4, pool=4, load=0.2, running=(1, 1), own=0.1)
    assert threads.choose_threads(10**6) == 4


def test_affinity_mask_and_numba_pool_cap_the_count(monkeypatch):
    mock_machine(monkeypatch, affinity=2, pool=8, load=0.0)
    assert threads.available_cores() == 2
    assert threads.choose_threads(10**6) == 2
    threads._cache.clear()
    mock_machine(monkeypatch, affinity=8, pool=3, load=0.0)
    assert threads.available_cores() == 3
    assert threads.choose_threads(10**6) == 3


def test_loaded_machine_runs_serial(monkeypatch):
    # the case: two cores, load 7
    mock_machine(monkeypatch, affinity=2, pool=2, load=7.0, running=(8, 1), own=1.0)
    assert threads.choose_threads(10**6) == 1


def test_load_of_this_process_alone_keeps_the_threads(monkeypatch):
    # load average 2.0, all of it this process's two threads
    mock_machine(monkeypatch, affinity=2, pool=2, load=2.0, running=(2, 2), own=1.95)
    assert threads.choose_threads(10**6) == 2


def test_small_loops_stay_serial(monkeypatch):
    mock_machine(monkeypatch, affinity=8, pool=8, load=0.0)
    assert threads.choose_threads(19_999) == 1
    assert threads.choose_threads(100, min_work=64) == 8


def test_choice_is_reused_until_refresh(monkeypatch):
    mock_machine(monkeypatch, affinity=2, pool=2, load=0.0)
    clock = [100.0]
    monkeypatch.setattr(threads.time, "monotonic", lambda: clock[0])
    assert threads.choose_threads(10**6) == 2
    monkeypatch.setattr(threads.os, "getloadavg", lambda: (5.0, 5.0, 5.0))
    clock[0] += 0.5 * threads.REFRESH_SECONDS
    assert threads.choose_threads(10**6) == 2  # cached
    clock[0] += threads.REFRESH_SECONDS
    assert threads.choose_threads(10**6) == 1  # re-read


def test_own_share_follows_the_one_minute_window(monkeypatch):
    monkeypatch.setattr(threads, "_own", {"t": 0.0, "cpu": 0.0, "share": float("nan")})
    # first reading: the average since import (here 10 s at one core)
    assert threads._own_share(10.0, 10.0) == pytest.approx(1.0)
    # a minute idle: the share decays by 1/e, like the load average
    assert threads._own_share(70.0, 10.0) == pytest.approx(np.exp(-1.0))


def test_running_now_reads_proc():
    reading = threads._running_now()
    if reading is None:
        pytest.skip("no /proc on this system")
    system, own = reading
    # this thread is running while it reads, so both counts include it
    assert own >= 1
    assert system >= own


def test_use_threads_restores_the_count():
    before = nb.get_num_threads()
    with threads.use_threads(1) as n:
        assert n == 1 and nb.get_num_threads() == 1
    assert nb.get_num_threads() == before
    with pytest.raises(RuntimeError):
        with threads.use_threads(1):
            raise RuntimeError("inside")
    assert nb.get_num_threads() == before


def test_rate_kernel_reads_the_live_budget():
    """The compiled rate on a large grid gives the same result on any budget."""
    cell = HeleShawCell(length=0.5, width=0.2, spacing=2e-3)  # 250 x 100 cells
    assert cell.shape[0] * cell.shape[1] >= 20_000
    eq = PorePressurePDE(cell, 1e5, 0.32)
    mask = np.zeros(cell.shape, dtype=bool)
    mask[:40, 45:55] = True
    eq.set_channel_mask(mask)
    kernel = eq.make_rate_kernel()
    P = np.random.default_rng(1).uniform(0.0, 1e5, cell.shape)
    eq.enforce_mask(P)
    before = int(threads.thread_budget[0])
    outs = []
    try:
        for n in (1, nb.config.NUMBA_NUM_THREADS):
            threads.thread_budget[0] = n
            out = np.empty(cell.shape)
            kernel(P, out)
            outs.append(out)
    finally:
        threads.thread_budget[0] = before
    from pde import ScalarField

    expected = eq.evolution_rate(ScalarField(cell.grid, P)).data
    scale = np.abs(expected).max()
    for out in outs:
        np.testing.assert_allclose(out, expected, rtol=0, atol=1e-12 * scale)
    assert nb.get_num_threads() >= 1


def test_solver_reports_the_threads_it_used(monkeypatch):
    """parallel=None follows the mocked load frame by frame; False and True are fixed."""
    from trackers import ChannelMaskTracker

    cell = HeleShawCell(length=0.3, width=0.16, spacing=2e-3)  # 150 x 80 = 12 000 cells
    masks = np.zeros((3,) + cell.shape, dtype=bool)
    for k in range(3):
        masks[k, : 5 + 5 * k, 38:42] = True
    # an idle 2-core machine: the solver may take both cores, but this grid is below
    # the 20 000 cells where threads pay, so the choice is one thread
    mock_machine(monkeypatch, affinity=2, pool=2, load=0.0)
    results = {}
    for parallel in (None, False):
        eq = PorePressurePDE(cell, 1e5, 0.32)
        state, info = eq.solve(eq.initial_state(), t_range=3e-3, solver="exponential",
                               parallel=parallel, tracker=[ChannelMaskTracker(masks, 1e-3, pde=eq)],
                               ret_info=True)
        results[parallel] = state.data
        assert info["solver"]["threads_frames"] == {1: 3}
        assert info["solver"]["threads_max"] == 1
    np.testing.assert_array_equal(results[None], results[False])


@pytest.mark.parametrize("load, expected", [(0.0, 2), (7.0, 1)])
def test_solver_follows_the_load_on_a_large_grid(monkeypatch, load, expected):
    from trackers import ChannelMaskTracker

    cell = HeleShawCell()  # the paper's 350 x 160 grid, above the 20 000 cells
    masks = np.zeros((2,) + cell.shape, dtype=bool)
    masks[:, :10, 78:82] = True
    masks[1, 10:20, 78:82] = True
    if nb.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba's pool has one thread")
    mock_machine(monkeypatch, affinity=2, pool=2, load=load, running=(1 + int(load), 1))
    eq = PorePressurePDE(cell, 1e5, 0.32)
    _, info = eq.solve(eq.initial_state(), t_range=2e-3, solver="exponential", tolerance=1e-3,
                       tracker=[ChannelMaskTracker(masks, 1e-3, pde=eq)], ret_info=True)
    assert info["solver"]["threads_frames"] == {expected: 2}
