"""Wall time per 1 ms frame on the paper grid: the paper's Crank–Nicolson against the
exponential solver on one and on two threads, measured in the same run.

    python benchmarks/exponential_threads.py [--frames 60]

Prints the per-frame times and the ratios. Run it on an otherwise idle machine: with
the cores shared, two threads wait for each other and lose (see benchmarks/README.md).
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


def exponential_per_frame(cell, masks, parallel: bool, tolerance: float,
                          repeats: int = 3) -> tuple[float, np.ndarray]:
    def run():
        eq = PorePressurePDE(cell, P_IN, diffusivity=D)
        t0 = time.perf_counter()
        state = eq.solve(eq.initial_state(), t_range=(len(masks) - 1) * FRAME, solver="exponential",
                         tolerance=tolerance, parallel=parallel,
                         tracker=[ChannelMaskTracker(masks, FRAME, pde=eq)])
        return (time.perf_counter() - t0) / (len(masks) - 1), state.data.copy()

    run()  # compile
    results = [run() for _ in range(repeats)]
    return min(r[0] for r in results), results[0][1]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--tolerance", type=float, default=1e-4,
                        help="solver tolerance relative to p_in (default 1e-4)")
    args = parser.parse_args(argv)
    cell = HeleShawCell()
    masks = growing_finger_masks(cell.shape, args.frames, seed=0)
    print(f"load average before: {os.getloadavg()[0]:.2f}")
    t0 = time.perf_counter()
    reference = crank_nicolson_reference(cell, P_IN, D, masks[:4], FRAME)
    t_cn = (time.perf_counter() - t0) / 4
    tol = args.tolerance
    t_serial, p_serial = exponential_per_frame(cell, masks, parallel=False, tolerance=tol)
    t_parallel, p_parallel = exponential_per_frame(cell, masks, parallel=True, tolerance=tol)
    # accuracy against the same solver at tolerance 1e-10 (itself checked against
    # scipy's expm_multiply to 1e-12 p_in in tests/solvers/test_solvers.py)
    _, p_exact = exponential_per_frame(cell, masks, parallel=False, tolerance=1e-10, repeats=1)
    err = float(np.abs(p_serial - p_exact).max() / P_IN)
    print(f"paper Crank-Nicolson (alpha = 1/2, scipy): {t_cn * 1e3:9.1f} ms per frame")
    print(f"exponential, tol {tol:.0e}, 1 thread        : {t_serial * 1e3:9.2f} ms per frame  "
          f"ratio {t_cn / t_serial:6.0f}x")
    print(f"exponential, tol {tol:.0e}, 2 threads       : {t_parallel * 1e3:9.2f} ms per frame  "
          f"ratio {t_cn / t_parallel:6.0f}x")
    print(f"serial and parallel results differ by {np.abs(p_serial - p_parallel).max() / P_IN:.1e} p_in; "
          f"error after {len(masks) - 1} frames against tolerance 1e-10: {err:.1e} p_in")
    print(f"load average after: {os.getloadavg()[0]:.2f}; {reference.shape[0]} CN frames timed")


if __name__ == "__main__":
    main()
