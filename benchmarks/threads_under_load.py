"""Serial, parallel and default thread counts of the compiled loops, idle and under load.

    python benchmarks/threads_under_load.py [--repeats 7] [--load-processes 2]

Three components, each timed with one thread (serial), with all of numba's threads
(parallel) and with the default choice (:func:`pde_granular.solvers.threads.choose_threads`):

* ``rate``: py-pde's explicit Euler loop around the compiled rate of
  ``PorePressurePDE`` on the paper's grid (350 × 160 cells, a branching finger), one
  call of the rate per step, 150 steps of 2.5 µs per timing;
* ``sweeps``: the exponential solver with the channel-mask tracker, 5 frames of 1 ms
  at tolerance 1e-3 on the same grid;
* ``dic-warm``: ``correlate`` of a 400 × 400 speckle pair (radius 20, step 5), warm
  start (every subset in one parallel region, the frame-to-frame case);
* ``dic-cold``: the same pair from FFT seeds (propagation in batches of 128 subsets).

Each phase (first "idle", then "loaded") runs the variants interleaved (serial,
parallel, default; then parallel, default, serial; …: the order rotates so that no
variant always follows the parallel one) for ``--repeats`` rounds and prints per
component the
median time, the spread (smallest–largest) and the medians of the per-round ratios
parallel/serial and default/serial, with the load average and the run queue beside.
A fourth variant, "serial again", repeats the serial run: its ratio to the serial one
is what the load alone does to two identical runs, the yardstick for the others. The
process CPU time of default against serial is printed too: where the default chose
one thread it does the serial run's work, and the CPU ratio shows it.
The loaded phase starts ``--load-processes`` busy-loop processes, each of which ends
by itself after ``--max-load-seconds``, and stops them in a ``finally`` block.

On a shared machine the "idle" phase is whatever the other users leave: the load
printed beside it says how idle it was.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from contextlib import contextmanager

import numba as nb
import numpy as np

from pde_granular import HeleShawCell, PorePressurePDE
from pde_granular.solvers import threads
from pde_granular.virtual import render_speckles, speckle_pattern
from pde_granular.virtual.fingers import growing_finger_masks
from trackers import ChannelMaskTracker
from trackers.dic import correlate

P_IN, D, FRAME = 100e3, 0.32, 1e-3
# "serial again" is the serial run once more: its ratio to "serial" is the spread that
# the machine's load alone puts between two identical runs
VARIANTS = ("serial", "parallel", "default", "serial again")
_BUSY = "import time\nend = time.monotonic() + {seconds}\nwhile time.monotonic() < end:\n    pass\n"


def load_text() -> str:
    """Load averages and the run queue, as /proc/loadavg has them."""
    try:
        with open("/proc/loadavg") as f:
            return " ".join(f.read().split()[:4])
    except OSError:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())


@contextmanager
def busy_load(n_processes: int, seconds: float):
    """``n_processes`` busy loops that end after ``seconds`` at the latest."""
    procs = []
    try:
        for _ in range(n_processes):
            procs.append(subprocess.Popen([sys.executable, "-c", _BUSY.format(seconds=seconds)]))
        time.sleep(1.0)  # let them reach the run queue
        yield procs
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def threads_of(variant: str, work: int, min_work: int) -> int:
    if variant.startswith("serial"):
        return 1
    if variant == "parallel":
        return int(nb.config.NUMBA_NUM_THREADS)
    return threads.choose_threads(work, min_work=min_work)


@nb.njit
def _euler_loop(kernel, P, rate, dt, steps):
    """py-pde's explicit Euler: one rate per step, ``P += dt·rate``."""
    for _ in range(steps):
        kernel(P, rate)
        for i in range(P.shape[0]):
            for j in range(P.shape[1]):
                P[i, j] += dt * rate[i, j]


def make_rate_case(cell, masks):
    eq = PorePressurePDE(cell, P_IN, D)
    eq.set_channel_mask(masks[-1])
    kernel = eq.make_rate_kernel()
    P0 = eq.initial_state().data.copy()

    def run(variant: str) -> float:
        n = threads_of(variant, P0.size, 20_000)
        P, rate = P0.copy(), np.empty_like(P0)
        before = int(threads.thread_budget[0])
        threads.thread_budget[0] = n  # what make_rate_kernel sets from the load
        try:
            t0, c0 = time.perf_counter(), time.process_time()
            _euler_loop(kernel, P, rate, 2.5e-6, 150)
            return time.perf_counter() - t0, time.process_time() - c0
        finally:
            threads.thread_budget[0] = before

    return run


def make_sweep_case(cell, masks):
    def run(variant: str) -> float:
        eq = PorePressurePDE(cell, P_IN, D)
        parallel = {"parallel": True, "default": None}.get(variant, False)
        with threads.use_threads(int(nb.config.NUMBA_NUM_THREADS)):
            t0, c0 = time.perf_counter(), time.process_time()
            eq.solve(eq.initial_state(), t_range=(len(masks) - 1) * FRAME, solver="exponential",
                     tolerance=1e-3, parallel=parallel,
                     tracker=[ChannelMaskTracker(masks, FRAME, pde=eq)])
            return time.perf_counter() - t0, time.process_time() - c0

    return run


def make_dic_case(warm: bool):
    pattern = speckle_pattern((400, 400), seed=16)
    ref = render_speckles(pattern, (400, 400))
    moved = render_speckles(pattern, (400, 400), displacement=(0.35, -0.25))

    def run(variant: str) -> float:
        parallel = {"parallel": True, "default": None}.get(variant, False)
        with threads.use_threads(int(nb.config.NUMBA_NUM_THREADS)):
            t0, c0 = time.perf_counter(), time.process_time()
            correlate(ref, moved, subset_radius=20, step=5,
                      initial_guess=(0.35, -0.25) if warm else None, parallel=parallel)
            return time.perf_counter() - t0, time.process_time() - c0

    return run


def measure(cases: dict, repeats: int) -> dict:
    """Interleaved timings: {component: {variant: [(wall, CPU) seconds per round]}}."""
    times = {name: {v: [] for v in VARIANTS} for name in cases}
    chosen = {name: [] for name in cases}
    for k in range(repeats):
        # the order of the variants rotates from round to round: a run right after
        # the parallel one finds the caches cold and numba's idle threads still spinning
        order = VARIANTS[k % len(VARIANTS):] + VARIANTS[: k % len(VARIANTS)]
        for name, run in cases.items():
            for variant in order:
                times[name][variant].append(run(variant))
            threads._cache.clear()
            chosen[name].append(threads.choose_threads(10**9, min_work=0))
    return {"times": times, "chosen": chosen}


def report(phase: str, result: dict, load_before: str, load_after: str) -> None:
    print(f"\n{phase}: load before {load_before}, after {load_after}")
    print("| component | serial [ms] | parallel [ms] | default [ms] | parallel / serial | "
          "default / serial | serial again / serial | default / serial, CPU | default threads |")
    print("|---|---|---|---|---:|---:|---:|---:|---|")
    for name, per in result["times"].items():
        cells = []
        wall = {v: np.array([w for w, _ in per[v]]) for v in VARIANTS}
        cpu = {v: np.array([c for _, c in per[v]]) for v in VARIANTS}
        for v in VARIANTS[:3]:
            t = wall[v] * 1e3
            cells.append(f"{np.median(t):.1f} ({t.min():.1f}–{t.max():.1f})")
        ratios = []
        for v in ("parallel", "default", "serial again"):
            r = wall[v] / wall["serial"]
            ratios.append(f"{np.median(r):.2f} ({r.min():.2f}–{r.max():.2f})")
        cpu_ratio = np.median(cpu["default"] / cpu["serial"])
        chosen = sorted(set(result["chosen"][name]))
        print(f"| {name} | {' | '.join(cells)} | {' | '.join(ratios)} | {cpu_ratio:.2f} "
              f"| {chosen} |")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=8)
    parser.add_argument("--load-processes", type=int, default=threads.available_cores())
    parser.add_argument("--max-load-seconds", type=float, default=300.0,
                        help="each busy loop ends by itself after this long")
    args = parser.parse_args(argv)
    cell = HeleShawCell()
    masks = growing_finger_masks(cell.shape, 6, advance=6.0, branching=0.3, seed=16)
    cases = {"rate": make_rate_case(cell, masks), "sweeps": make_sweep_case(cell, masks),
             "dic-warm": make_dic_case(True), "dic-cold": make_dic_case(False)}
    for run in cases.values():  # compile every path once
        for v in VARIANTS:
            run(v)
    print(f"cores usable: {threads.available_cores()}, numba pool "
          f"{nb.config.NUMBA_NUM_THREADS}, threading layer {nb.threading_layer()}")
    before = load_text()
    idle = measure(cases, args.repeats)
    report("idle (other users' load only)", idle, before, load_text())
    with busy_load(args.load_processes, args.max_load_seconds):
        before = load_text()
        loaded = measure(cases, args.repeats)
        after = load_text()
    report(f"loaded (+{args.load_processes} busy-loop processes)", loaded, before, after)
    print("\nload = [1 min, 5 min, 15 min, running/total tasks]; times per timing, median "
          "(min–max); ratios are medians over rounds of the interleaved pairs")


if __name__ == "__main__":
    main()
