"""Where one frame's CPU time goes in the exponential solver, on the speed-ratio case.

    python benchmarks/frame_breakdown.py [--frames 30] [--tolerance 1e-3] [--repeats 200]

Case of ``speed_ratios.py`` (issue 16): the paper's grid (350 × 160 cells of 2 mm),
D = 0.32 m²/s, the branching finger ``growing_finger_masks(seed=16, branching=0.3,
advance=4)``, one mask per 1 ms frame. Each stage of a frame is timed on its own, as
the tracker and the stepper call it, on one thread, in process CPU time (mean over
``--repeats`` calls between frames 19 and 20 of the film), beside the whole run's CPU
time per frame; what is left is py-pde's controller and the trackers' bookkeeping.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from pde_granular import HeleShawCell, PorePressurePDE
from pde_granular.solvers import _sweeps
from pde_granular.solvers.exponential import _DiffusionPropagator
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

    def run() -> tuple[float, dict]:
        eq = PorePressurePDE(cell, P_IN, D)
        with use_threads(1):
            _, info = eq.solve(eq.initial_state(), t_range=args.frames * FRAME,
                               solver="exponential", tolerance=args.tolerance, parallel=False,
                               tracker=[ChannelMaskTracker(masks, FRAME, pde=eq)], ret_info=True)
        return info["solver"]

    run()
    c0 = time.process_time()
    info = run()
    total = (time.process_time() - c0) / args.frames * 1e6
    sweeps = info["rate_evaluations"] / args.frames

    eq = PorePressurePDE(cell, P_IN, D, channel_mask=before)
    state = eq.initial_state()
    prop = _DiffusionPropagator(eq)
    P = np.empty(cell.shape)
    a, b, acc = prop.work
    # pressures of the right size in every buffer (uninitialised memory can hold
    # subnormal numbers, which slow a sweep several times)
    rng = np.random.default_rng(0)
    for buf in (state.data, a, b, acc):
        buf[...] = rng.uniform(0.0, P_IN, cell.shape)
    rho = eq.stiffness()
    r = args.repeats
    stages = {}

    def mask_pair():  # one update forth and one back: both add or remove a frame's cells
        eq.set_channel_mask(mask, state=state)
        eq.set_channel_mask(before, state=state)

    stages["tracker: set_channel_mask (mask, edge terms, state held at p_in)"] = cpu_us(mask_pair, r) / 2
    eq.set_channel_mask(mask, state=state)

    def refresh():
        prop._version = None  # as after a mask change
        prop.refresh()

    stages["stepper: state copy, finiteness, mask, value range"] = cpu_us(
        lambda: _sweeps.load_state(state.data, P, eq.channel_mask, P_IN), r)
    stages["stepper: propagator refresh (copies, cell lists)"] = cpu_us(refresh, r)
    stages["stepper: stiffness, bounds"] = cpu_us(
        lambda: (eq.stiffness(), eq.invariant_bounds(0.0, P_IN)), r)
    n_m, n_e = prop.n_masked, prop.n_edges
    args_sweep = (P, a, b, prop._masked[:n_m], prop._edges[:n_e], prop._edge_extra[:n_e],
                  prop._saved[:n_m], 0.1, 2.0, 2.0 * D / rho, P_IN, 0.0, prop.idx2, prop.idy2,
                  False)
    with use_threads(1):
        one = cpu_us(lambda: _sweeps.clenshaw_sparse(*args_sweep), r)
    stages[f"sweeps: {sweeps:.0f} × clenshaw_sparse ({one:.1f} µs each)"] = sweeps * one
    stages["sweeps: zeroing the two iterates"] = cpu_us(lambda: (a.fill(0.0), b.fill(0.0)), r)
    stages["finish: sum, clip"] = cpu_us(lambda: _sweeps._finish(P, P, acc, 0.0, -1.0, 2 * P_IN), r)
    stages["stepper: state written back"] = cpu_us(lambda: state.data.__setitem__(Ellipsis, P), r)
    listed = sum(stages.values())
    print(f"\nCPU per frame, one thread, tolerance {args.tolerance:g}:\n")
    print("| stage | µs per frame | share of the run |")
    print("|---|---:|---:|")
    for name, us in stages.items():
        print(f"| {name} | {us:.1f} | {us / total * 100:.1f} % |")
    print(f"| rest (py-pde controller, trackers, Python) | {total - listed:.1f} | "
          f"{(total - listed) / total * 100:.1f} % |")
    print(f"| **whole run, per frame** | {total:.1f} | 100 % |")
    print(f"\nload average at the end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
