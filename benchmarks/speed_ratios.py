"""Speed ratios of the README, measured interleaved in one run, and the solver's floor.

    python benchmarks/speed_ratios.py [--rounds 5] [--frames 30] [--cn-frames 3]
    python benchmarks/speed_ratios.py --floor-only

**Case** (issue 16): the paper's grid (350 × 160 cells of 2 mm), D = 0.32 m²/s,
p_in = 100 kPa, 30 channel masks of a branching finger
(``growing_finger_masks(seed=16, branching=0.3, advance=4)``, a sequence no test
uses), one mask per 1 ms frame set by ``ChannelMaskTracker``, from rest. Target: a
maximum error below 1e-4 p_in over all frame ends and cells.

**Error** against the exponential solver at tolerance 1e-11, which is itself checked
in this run against ``scipy.sparse.linalg.expm_multiply`` of the augmented operator
of :func:`pde_granular.operators.laplacian_system` (an independent implementation of
the stencil) on the first frames.

**Time**: every method runs once per round, the rounds interleave the methods
(A B C … A B C …). A run's time per frame is taken between its first and its last
tracker call (compilation excluded), wall clock and process CPU; the paper's
Crank–Nicolson (scipy, LU once per frame) runs ``--cn-frames`` frames per round. Each
ratio is baseline / candidate within a round; the table gives the median over rounds
and the smallest–largest. The load average is printed beside every round.

**Floor** (``--floor-only`` prints it alone): for tolerances 1e-3 … 1e-8 the sweeps
per frame of ``exponential``, the cost of one of its sweeps, and the cost of a plain
numba 5-point stencil ``out = w + s ∇²w`` on the same grid (no mask, no
accumulation), all on one thread and in process CPU time, the sweep timings
interleaved with the solver runs; floor = sweeps × plain stencil (float64). The
solver's default (``precision="auto"``) runs the sweeps of tolerances from 1e-3 up in
float32 (the column "sweeps in"), which can go below that floor; the rounds also
run tolerance 1e-3 with the float64 sweeps (``precision="double"``) beside it.
"""

from __future__ import annotations

import argparse
import os
import time

import numba as nb
import numpy as np
from pde.trackers.base import TrackerBase

from pde_granular import HeleShawCell, PorePressurePDE, crank_nicolson_reference
from pde_granular.references.exact import exact_frames
from pde_granular.solvers import _sweeps
from pde_granular.solvers.threads import use_threads
from pde_granular.virtual.fingers import growing_finger_masks
from trackers import ChannelMaskTracker

P_IN, D, FRAME = 100e3, 0.32, 1e-3
TARGET = 1e-4
FLOOR_TOLERANCES = (1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8)


def case_masks(cell: HeleShawCell, n_frames: int) -> np.ndarray:
    return growing_finger_masks(cell.shape, n_frames, advance=4.0, branching=0.3, seed=16)


def load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


class _Clock(TrackerBase):
    """Wall and CPU time at every frame end; copies the state if asked."""

    def __init__(self, keep: bool):
        super().__init__(interrupts=FRAME)
        self.keep = keep
        self.wall: list[float] = []
        self.cpu: list[float] = []
        self.frames: list[np.ndarray] = []

    def handle(self, field, t):
        self.wall.append(time.perf_counter())
        self.cpu.append(time.process_time())
        if self.keep and t > 0.5 * FRAME:
            self.frames.append(field.data.copy())


def run_pypde(cell, masks, keep=False, threads=1, **solve):
    """(frames, wall per frame, CPU per frame, solver info) of one py-pde run."""
    eq = PorePressurePDE(cell, P_IN, D)
    clock = _Clock(keep)
    with use_threads(threads):
        _, info = eq.solve(eq.initial_state(), t_range=len(masks) * FRAME,
                           tracker=[clock, ChannelMaskTracker(masks, FRAME, pde=eq)],
                           ret_info=True, **solve)
    n = len(clock.wall) - 1
    return (np.array(clock.frames), (clock.wall[-1] - clock.wall[0]) / n,
            (clock.cpu[-1] - clock.cpu[0]) / n, info["solver"])


def run_cn(cell, masks, keep=False):
    t0, c0 = time.perf_counter(), time.process_time()
    frames = crank_nicolson_reference(cell, P_IN, D, masks, FRAME, alpha=0.5)
    n = len(masks)
    return frames, (time.perf_counter() - t0) / n, (time.process_time() - c0) / n, {}


def methods(cell, masks, cn_frames: int) -> dict:
    """name -> runner(keep) returning (frames, wall/frame, cpu/frame, info)."""

    def exp(tol, threads, precision="auto"):
        return lambda keep: run_pypde(cell, masks, keep, threads=threads, solver="exponential",
                                      tolerance=tol, parallel=threads > 1, precision=precision)

    def euler(steps):
        return lambda keep: run_pypde(cell, masks, keep, threads=1, solver="euler",
                                      dt=FRAME / steps, adaptive=False, backend="numba")

    return {
        "exponential tol 1e-3, 1 thread": exp(1e-3, 1),
        "exponential tol 1e-3, 2 threads": exp(1e-3, 2),
        # the default at 1e-3 runs the sweeps in float32; these are the float64 sweeps
        "exponential tol 1e-3 float64, 1 thread": exp(1e-3, 1, "double"),
        "exponential tol 1e-3 float64, 2 threads": exp(1e-3, 2, "double"),
        "exponential tol 1e-4, 1 thread": exp(1e-4, 1),
        "exponential tol 1e-4, 2 threads": exp(1e-4, 2),
        # 3.03 µs is next to the stability limit 2/ρ = 3.125 µs; the error falls
        # linearly with dt, 0.5 µs is the first of these below the target
        **{f"py-pde euler dt {FRAME / n * 1e6:.2f} µs": euler(n) for n in (330, 1000, 2000)},
        "py-pde crank-nicolson dt 2.50 µs": lambda keep: run_pypde(
            cell, masks[:cn_frames], keep, threads=1, solver="crank-nicolson", dt=FRAME / 400,
            backend="numba"),
        "paper Crank–Nicolson (scipy)": lambda keep: run_cn(cell, masks[:cn_frames], keep),
    }


def ratios_table(times: dict, errors: dict, work: dict) -> None:
    names = list(times)
    print("\n| method | max error / p_in | wall per frame [ms] | CPU per frame [ms] | sweeps or steps per frame |")
    print("|---|---:|---:|---:|---:|")
    for name in names:
        wall = np.array([w for w, _ in times[name]]) * 1e3
        cpu = np.array([c for _, c in times[name]]) * 1e3
        print(f"| {name} | {errors[name]:.1e} | {np.median(wall):.3g} ({wall.min():.3g}–{wall.max():.3g}) "
              f"| {np.median(cpu):.3g} | {work.get(name, '–')} |")
    ok = [n for n in names if errors[n] < TARGET]
    builtins = [n for n in ok if n.startswith("py-pde")]
    base = min(builtins, key=lambda n: np.median([w for w, _ in times[n]])) if builtins else None
    cn = "paper Crank–Nicolson (scipy)"
    print(f"\nfastest py-pde built-in below {TARGET:g} p_in: {base}")
    print("\n| candidate | baseline | ratio, wall: median (min–max) | ratio, CPU: median |")
    print("|---|---|---:|---:|")
    for cand in (n for n in ok if n.startswith("exponential")):
        for ref in ([base] if base else []) + [cn]:
            w = np.array([a[0] / b[0] for a, b in zip(times[ref], times[cand])])
            c = np.array([a[1] / b[1] for a, b in zip(times[ref], times[cand])])
            print(f"| {cand} | {ref} | {np.median(w):.0f}× ({w.min():.0f}–{w.max():.0f}) | {np.median(c):.0f}× |")


@nb.njit(cache=True, boundscheck=False)
def plain_stencil(w, out, s, idx2, idy2):
    """``out = w + s ∇²w`` on the interior: the cheapest application of the operator."""
    nx, ny = w.shape
    for i in range(1, nx - 1):
        for j in range(1, ny - 1):
            c = w[i, j]
            out[i, j] = c + s * ((w[i - 1, j] + w[i + 1, j] - 2.0 * c) * idx2
                                 + (w[i, j - 1] + w[i, j + 1] - 2.0 * c) * idy2)


def sweep_kernels(cell, mask, calls: int = 100) -> dict:
    """name -> timer() returning the CPU µs of one sweep (mean over ``calls``), one thread.

    The solver's Chebyshev sweep (``clenshaw_sparse``) in float64 and in float32, the
    earlier one with the mask select in its loop (``clenshaw_serial``) and the plain
    stencil (float64).
    """
    dx, dy = cell.spacings
    idx2, idy2 = 1 / dx**2, 1 / dy**2
    rng = np.random.default_rng(0)
    u, v, out = (rng.uniform(0, P_IN, cell.shape) for _ in range(3))
    extra = np.zeros(cell.shape)
    sd = 2.0 * D / (8 * D * idx2)
    masked, edges, edge_extra = _sweeps._sparse_cells(mask, extra)
    saved = np.empty(masked.size)
    f4 = np.float32
    u4, v4, out4 = (x.astype(f4) for x in (u, v, out))
    edge_extra4, saved4 = edge_extra.astype(f4), np.empty(masked.size, dtype=f4)
    kernels = {
        "solver sweep (clenshaw_sparse)": lambda: _sweeps.clenshaw_sparse(
            v, u, out, masked, edges, edge_extra, saved, 0.1, 2.0, sd, P_IN, 0.0, idx2, idy2,
            False),
        "solver sweep in float32 (clenshaw_sparse)": lambda: _sweeps.clenshaw_sparse(
            v4, u4, out4, masked, edges, edge_extra4, saved4, f4(0.1), f4(2.0), f4(sd), f4(P_IN),
            f4(0.0), f4(idx2), f4(idy2), False),
        "earlier sweep with the mask select (clenshaw_serial)": lambda: _sweeps.clenshaw_serial(
            v, u, out, mask, extra, 0.1, 2.0, sd, P_IN, 0.0, idx2, idy2),
        "plain numba 5-point stencil": lambda: plain_stencil(u, out, sd, idx2, idy2),
    }

    def timer(f):
        def run() -> float:
            with use_threads(1):
                f()
                c0 = time.process_time()
                for _ in range(calls):
                    f()
                return (time.process_time() - c0) / calls * 1e6
        return run

    return {name: timer(f) for name, f in kernels.items()}


def floor_table(cell, masks, reference, rounds: int) -> None:
    """Sweeps per frame × cost per sweep, interleaved with the solver runs (CPU time).

    CPU time, not wall: everything here runs on one thread, and on a shared machine
    the wall time of a single-threaded loop includes the time spent waiting for a core.
    """
    timers = sweep_kernels(cell, masks[-1])
    costs = {name: [] for name in timers}
    runs = {tol: [] for tol in FLOOR_TOLERANCES}
    errors, sweeps, precision = {}, {}, {}
    for r in range(rounds):
        for name, timer in timers.items():
            costs[name].append(timer())
        for tol in FLOOR_TOLERANCES:
            frames, wall, cpu, info = run_pypde(cell, masks, keep=r == 0, threads=1,
                                                solver="exponential", tolerance=tol,
                                                parallel=False)
            runs[tol].append(cpu)
            if r == 0:
                errors[tol] = float(np.abs(frames - reference).max() / P_IN)
                sweeps[tol] = info["rate_evaluations"] / len(masks)
                precision[tol] = info["precision"]
    costs = {name: np.array(c) for name, c in costs.items()}
    plain = costs["plain numba 5-point stencil"]
    print(f"\ncost of one sweep, CPU time, one thread, {cell.shape[0]} × {cell.shape[1]} cells, "
          f"{rounds} rounds interleaved with the runs below, load {load()}:\n")
    print("| sweep | µs: median (min–max) | / plain stencil |")
    print("|---|---:|---:|")
    for name, c in costs.items():
        print(f"| {name} | {np.median(c):.1f} ({c.min():.1f}–{c.max():.1f}) | "
              f"{np.median(c / plain):.2f} |")
    p_us = float(np.median(plain))
    print("\n| tolerance | sweeps in | max error / p_in | sweeps per frame "
          "| floor = sweeps × plain stencil [ms] | measured CPU per frame, 1 thread [ms] "
          "| measured / floor |")
    print("|---|---|---:|---:|---:|---:|---:|")
    for tol in FLOOR_TOLERANCES:
        cpu = np.array(runs[tol]) * 1e3
        floor = sweeps[tol] * p_us * 1e-3
        bits = "float32" if precision[tol] == "single" else "float64"
        print(f"| {tol:.0e} | {bits} | {errors[tol]:.1e} | {sweeps[tol]:.0f} | {floor:.2f} | "
              f"{np.median(cpu):.2f} ({cpu.min():.2f}–{cpu.max():.2f}) | {np.median(cpu) / floor:.2f} |")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--cn-frames", type=int, default=3)
    parser.add_argument("--check-frames", type=int, default=2,
                        help="frames of the reference checked against expm_multiply")
    parser.add_argument("--floor-only", action="store_true")
    args = parser.parse_args(argv)
    cell = HeleShawCell()
    masks = case_masks(cell, args.frames)
    print(f"case: {cell.shape[0]} × {cell.shape[1]} cells, {len(masks)} masks, channel "
          f"{masks[-1].mean() * 100:.1f} % of the cell at the end; load {load()}")
    reference, *_ = run_pypde(cell, masks, keep=True, threads=1, solver="exponential",
                              tolerance=1e-11, parallel=False)
    if args.check_frames:
        exact = exact_frames(cell, P_IN, D, masks[: args.check_frames], FRAME)
        gap = np.abs(reference[: args.check_frames] - exact).max() / P_IN
        print(f"reference (exponential, tol 1e-11) against expm_multiply over the first "
              f"{args.check_frames} frames: {gap:.1e} p_in")
    if not args.floor_only:
        runners = methods(cell, masks, args.cn_frames)
        times = {name: [] for name in runners}
        errors, work = {}, {}
        for name, run in runners.items():  # compile, and the error of each method
            frames, _, _, info = run(True)
            errors[name] = float(np.abs(frames - reference[: len(frames)]).max() / P_IN)
            if "rate_evaluations" in info:
                work[name] = f"{info['rate_evaluations'] / len(frames):.0f} sweeps"
            elif "steps" in info:
                work[name] = f"{info['steps'] / len(frames):.0f} steps"
        for r in range(args.rounds):
            for name, run in runners.items():
                _, wall, cpu, _ = run(False)
                times[name].append((wall, cpu))
            print(f"round {r + 1}: load {load()}", flush=True)
        ratios_table(times, errors, work)
    floor_table(cell, masks, reference, max(3, args.rounds // 2 + 1))
    print(f"\nload average at the end: {load()}")


if __name__ == "__main__":
    main()
