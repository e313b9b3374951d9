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


def exponential_per_frame(cell, masks, parallel: bool, repeats: int = 3) -> tuple[float, np.ndarray]:
    def run():
        eq = PorePressurePDE(cell, P_IN, diffusivity=D)
        t0 = time.perf_counter()
        state = eq.solve(eq.initial_state(), t_range=(len(masks) - 1) * FRAME, solver="exponential",
                         tolerance=1e-4, parallel=parallel,
                         tracker=[ChannelMaskTracker(masks, FRAME, pde=eq)])
        return (time.perf_counter() - t0) / (len(masks) - 1), state.data.copy()

    run()  # compile
    results = [run() for _ in range(repeats)]
    return min(r[0] for r in results), results[0][1]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=60)
    args = parser.parse_args(argv)
    cell = HeleShawCell()
    masks = growing_finger_masks(cell.shape, args.frames, seed=0)
    print(f"load average before: {os.getloadavg()[0]:.2f}")
    t0 = time.perf_counter()
    reference = crank_nicolson_reference(cell, P_IN, D, masks[:4], FRAME)
    t_cn = (time.perf_counter() - t0) / 4
    t_serial, p_serial = exponential_per_frame(cell, masks, parallel=False)
    t_parallel, p_parallel = exponential_per_frame(cell, masks, parallel=True)
    short = crank_nicolson_reference(cell, P_IN, D, masks, FRAME)[-2]
    short[masks[-1]] = P_IN  # the run's last record already holds the last mask
    err = float(np.abs(p_serial - short).max() / P_IN)
    print(f"paper Crank-Nicolson (alpha = 1/2, scipy): {t_cn * 1e3:9.1f} ms per frame")
    print(f"exponential, tol 1e-4, 1 thread          : {t_serial * 1e3:9.2f} ms per frame  "
          f"ratio {t_cn / t_serial:6.0f}x")
    print(f"exponential, tol 1e-4, 2 threads         : {t_parallel * 1e3:9.2f} ms per frame  "
          f"ratio {t_cn / t_parallel:6.0f}x")
    print(f"serial and parallel results differ by {np.abs(p_serial - p_parallel).max() / P_IN:.1e} p_in; "
          f"exponential vs Crank-Nicolson at the last frame: {err:.1e} p_in")
    print(f"load average after: {os.getloadavg()[0]:.2f}; {reference.shape[0]} CN frames timed")


if __name__ == "__main__":
    main()
