"""Where one frame's CPU time goes in the exponential solver, on the speed-ratio case.

    python benchmarks/frame_breakdown.py [--frames 30] [--tolerance 1e-3] [--repeats 200]

Case of ``speed_ratios.py`` (issue 16): the paper's grid (350 × 160 cells of 2 mm),
D = 0.32 m²/s, the branching finger ``growing_finger_masks(seed=16, branching=0.3,
advance=4)``, one mask per 1 ms frame, one thread, process CPU time. The run's time
is split inside the run itself, by timing the tracker's calls, the stepper's calls,
and within them the propagator's refresh and its Chebyshev call; the parts of that
call (one sweep, zeroing the iterates, the finish) are then timed on their own
(mean over ``--repeats`` calls, frame 20's mask).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from pde import Controller

from pde_granular import HeleShawCell, PorePressurePDE
from pde_granular.solvers import _sweeps
from pde_granular.solvers.exponential import ExponentialSolver, _DiffusionPropagator
from pde_granular.solvers.threads import use_threads
from pde_granular.virtual.fingers import growing_finger_masks
from trackers import ChannelMaskTracker

P_IN, D, FRAME = 100e3, 0.32, 1e-3


def cpu_us(f, repeats: int) -> float:
    f()
    c0 = time.process_time()
    for _ in range(repeats):
        f()
    return (time.process_time() - c0) / repeats * 1e6


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--tolerance", type=float, default=1e-3)
    parser.add_argument("--repeats", type=int, default=200)
    args = parser.parse_args(argv)
    cell = HeleShawCell()
    masks = growing_finger_masks(cell.shape, args.frames, advance=4.0, branching=0.3, seed=16)
    k = min(20, args.frames - 1)
    before, mask = masks[k - 1], masks[k]
    added = [int((masks[i] & ~masks[i - 1]).sum()) for i in range(1, args.frames)]
    print(f"case: {cell.shape[0]} × {cell.shape[1]} cells, {args.frames} masks, "
          f"{np.mean(added):.0f} cells added per frame (mean), {int(masks[-1].sum())} in the "
          f"last mask; load {' '.join(f'{x:.2f}' for x in os.getloadavg())}")

    clock: dict[str, float] = {}

    def timed(name, f):
        def wrapper(*a, **k):
            c0 = time.process_time()
            try:
                return f(*a, **k)
            finally:
                clock[name] = clock.get(name, 0.0) + time.process_time() - c0
        return wrapper

    def run(timing: bool) -> dict:
        eq = PorePressurePDE(cell, P_IN, D)
        tracker = ChannelMaskTracker(masks, FRAME, pde=eq)
        solver = ExponentialSolver(eq, tolerance=args.tolerance, parallel=False)
        if timing:  # attribute the run's CPU time to its parts, in the run itself
            tracker.handle = timed("tracker", tracker.handle)
            make = solver.make_stepper

            def make_stepper(state, dt=None):
                stepper = make(state, dt)
                prop = _last_propagator[0]
                prop.chebyshev = timed("chebyshev", prop.chebyshev)
                prop.refresh = timed("refresh", prop.refresh)
                return timed("stepper", stepper)

            solver.make_stepper = make_stepper
        with use_threads(1):
            Controller(solver, t_range=args.frames * FRAME, tracker=[tracker]).run(
                eq.initial_state())
        return solver.info

    _last_propagator: list = [None]
    init = _DiffusionPropagator.__init__

    def keep(self, *a, **k):
        init(self, *a, **k)
        _last_propagator[0] = self

    _DiffusionPropagator.__init__ = keep
    run(False)
    c0 = time.process_time()
    info = run(True)
    total = (time.process_time() - c0) / args.frames * 1e6
    _DiffusionPropagator.__init__ = init
    per = {name: v / args.frames * 1e6 for name, v in clock.items()}
    sweeps = info["rate_evaluations"] / args.frames

    # the parts of one propagator call, timed on their own between frames 19 and 20
    eq = PorePressurePDE(cell, P_IN, D, channel_mask=before)
    eq.set_channel_mask(mask)
    prop = _DiffusionPropagator(eq)
    a, b, acc = prop.work
    rng = np.random.default_rng(0)
    P = rng.uniform(0.0, P_IN, cell.shape)
    # pressures of the right size in every buffer (uninitialised memory can hold
    # subnormal numbers, which slow a sweep several times)
    for buf in (a, b, acc):
        buf[...] = rng.uniform(0.0, P_IN, cell.shape)
    n_m, n_e = prop.n_masked, prop.n_edges
    rho = eq.stiffness()
    with use_threads(1):
        one = cpu_us(lambda: _sweeps.clenshaw_sparse(
            P, a, b, prop._masked[:n_m], prop._edges[:n_e], prop._edge_extra[:n_e],
            prop._saved[:n_m], 0.1, 2.0, 2.0 * D / rho, P_IN, 0.0, prop.idx2, prop.idy2,
            False), args.repeats)
    zero = cpu_us(lambda: (a.fill(0.0), b.fill(0.0)), args.repeats)
    finish = cpu_us(lambda: _sweeps._sum_clip(P, acc, 0.0, -1.0, 2 * P_IN), args.repeats)

    rows = [
        ("tracker: `set_channel_mask` (mask, edge terms, state held at p_in) and its frame logic",
         per["tracker"]),
        ("stepper: copies in and out, finiteness, mask, value range, bounds, thread choice",
         per["stepper"] - per["chebyshev"] - per["refresh"]),
        ("stepper: propagator refresh (mask and edge copies, cell lists)", per["refresh"]),
        (f"propagator: {sweeps:.0f} sweeps, zeroing, finish (separately: {sweeps:.0f} × "
         f"{one:.1f} µs, {zero:.1f} µs, {finish:.1f} µs)", per["chebyshev"]),
        ("setup of the run, py-pde controller and the rest", total - per["tracker"] - per["stepper"]),
    ]
    print(f"\nCPU per frame, one thread, tolerance {args.tolerance:g}, timed inside one run:\n")
    print("| stage | µs per frame | share |")
    print("|---|---:|---:|")
    for name, us in rows:
        print(f"| {name} | {us:.1f} | {us / total * 100:.1f} % |")
    print(f"| **whole run, per frame** | {total:.1f} | 100 % |")
    print(f"\noutside the propagator's call: {total - per['chebyshev']:.1f} µs per frame "
          f"({(total - per['chebyshev']) / one:.1f} sweeps' worth)")
    print(f"\nload average at the end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
