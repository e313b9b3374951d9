"""Wall time per 1 ms frame on the paper grid: the paper's Crank–Nicolson against the
exponential solver on one and on two threads, interleaved in one run.

    python benchmarks/exponential_threads.py [--frames 30] [--rounds 5] [--tolerance 1e-4]

Each round runs the three once (A B C, A B C, …): the paper's scheme on its first
4 frames, the exponential solver on all frames with ``parallel=False`` and with
``parallel=True``. Prints the median (smallest–largest) per-frame time of each, and
the ratios taken within each round, with the load average of every round beside. On
a machine whose cores are busy two threads wait for each other and lose; the README's
*Speed* paragraph has the complete, interleaved comparison (``speed_ratios.py``).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from pde_granular import HeleShawCell, PorePressurePDE, crank_nicolson_reference
from pde_granular.virtual.fingers import growing_finger_masks
from trackers import ChannelMaskTracker

P_IN, D, FRAME = 100e3, 0.32, 1e-3


def exponential_run(cell, masks, parallel: bool, tolerance: float) -> tuple[float, np.ndarray]:
    """(wall time per frame [s], final state) of one run over all masks."""
    eq = PorePressurePDE(cell, P_IN, diffusivity=D)
    t0 = time.perf_counter()
    state = eq.solve(eq.initial_state(), t_range=(len(masks) - 1) * FRAME, solver="exponential",
                     tolerance=tolerance, parallel=parallel,
                     tracker=[ChannelMaskTracker(masks, FRAME, pde=eq)])
    return (time.perf_counter() - t0) / (len(masks) - 1), state.data.copy()


def cn_run(cell, masks) -> float:
    t0 = time.perf_counter()
    crank_nicolson_reference(cell, P_IN, D, masks[:4], FRAME)
    return (time.perf_counter() - t0) / 4


def spread(values) -> str:
    v = np.asarray(values) * 1e3
    return f"{np.median(v):9.2f} ms ({v.min():.2f}–{v.max():.2f})"


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--tolerance", type=float, default=1e-4,
                        help="solver tolerance relative to p_in (default 1e-4)")
    args = parser.parse_args(argv)
    cell = HeleShawCell()
    masks = growing_finger_masks(cell.shape, args.frames, seed=0)
    tol = args.tolerance
    for parallel in (False, True):  # compile
        exponential_run(cell, masks[:3], parallel, tol)
    times = {"cn": [], "serial": [], "parallel": []}
    for k in range(args.rounds):
        times["cn"].append(cn_run(cell, masks))
        t, p_serial = exponential_run(cell, masks, False, tol)
        times["serial"].append(t)
        t, p_parallel = exponential_run(cell, masks, True, tol)
        times["parallel"].append(t)
        print(f"round {k + 1}: load {' '.join(f'{x:.2f}' for x in os.getloadavg())}", flush=True)
    # accuracy against the same solver at tolerance 1e-10 (itself checked against
    # scipy's expm_multiply to 1e-12 p_in in tests/solvers/test_solvers.py)
    _, p_exact = exponential_run(cell, masks, False, 1e-10)
    err = float(np.abs(p_serial - p_exact).max() / P_IN)
    cn = np.array(times["cn"])
    print(f"paper Crank-Nicolson (alpha = 1/2, scipy): {spread(cn)} per frame")
    for name in ("serial", "parallel"):
        ratio = cn / np.array(times[name])
        label = "1 thread " if name == "serial" else "2 threads"
        print(f"exponential, tol {tol:.0e}, {label}: {spread(times[name])} per frame, ratio "
              f"{np.median(ratio):.0f}x ({ratio.min():.0f}–{ratio.max():.0f})")
    print(f"serial and parallel results differ by {np.abs(p_serial - p_parallel).max() / P_IN:.1e} p_in; "
          f"error after {len(masks) - 1} frames against tolerance 1e-10: {err:.1e} p_in")


if __name__ == "__main__":
    main()
