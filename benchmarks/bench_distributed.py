"""Frame-pair DIC: serial against Dask workers on this machine, in one run.

Renders a speckle film with a known smooth motion, warms up the compiled kernels in
this process and on every worker, then times ``correlate_sequence`` three ways on the
same frames and block size:

* serial, one numba thread (``parallel=False``),
* serial, numba threads on all cores (``parallel=True``, the default of a serial run),
* a ``LocalCluster`` of ``--workers`` single-threaded worker processes.

It prints the wall times and the ratios serial / distributed, and checks that the
distributed result equals the serial one bit for bit. Cluster start-up is timed apart.

    python benchmarks/bench_distributed.py --size 256 --frames 41 --workers 2
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import xarray as xr


def render_film(size: int, n: int, seed: int = 0) -> np.ndarray:
    from pde_granular.virtual import render_speckles, speckle_pattern

    pattern = speckle_pattern((size, size), seed=seed)
    c = size / 2

    def motion(k):
        # a slow rotation plus stretch, so every subset moves differently
        return lambda x, y: (0.2 * k * (1 + 0.002 * (x - c)) - 0.001 * k * (y - c),
                             0.1 * k + 0.001 * k * (x - c))

    return np.stack([render_speckles(pattern, (size, size), displacement=motion(k), bit_depth=16)
                     for k in range(n)])


def warm_up(size: int, subset_radius: int, step: int) -> float:
    """Compile (or load from cache) the DIC kernels in the calling process."""
    from trackers.dic import correlate

    t0 = time.perf_counter()
    film = render_film(size, 2)
    for parallel in (False, True):
        correlate(film[0], film[1], subset_radius, step, parallel=parallel)
    return time.perf_counter() - t0


def timed(label, fn):
    t0 = time.perf_counter()
    out = fn()
    dt = time.perf_counter() - t0
    print(f"{label:<44s} {dt:8.2f} s")
    return out, dt


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=256, help="frame side [px]")
    parser.add_argument("--frames", type=int, default=41)
    parser.add_argument("--block", type=int, default=5, help="frame pairs per task")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--subset-radius", type=int, default=20)
    parser.add_argument("--step", type=int, default=3)
    args = parser.parse_args()

    import distributed

    from pde_granular.app.distributed import correlate_sequence

    dic = {"subset_radius": args.subset_radius, "step": args.step, "block_size": args.block}
    frames = render_film(args.size, args.frames)
    print(f"{args.frames} frames of {args.size} x {args.size} px, subsets r = "
          f"{args.subset_radius} px every {args.step} px, {args.block} pairs per task, "
          f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} before the run")
    tmp = Path(tempfile.mkdtemp())
    small = min(args.size, 2 * args.subset_radius + 40)
    warm_up(small, args.subset_radius, args.step)

    path1, t_serial1 = timed("serial, 1 numba thread", lambda: correlate_sequence(
        frames, tmp / "serial1", parallel=False, **dic))
    pathn, t_serialn = timed("serial, numba threads on all cores", lambda: correlate_sequence(
        frames, tmp / "serialn", **dic))
    (cluster, client), t_start = timed(f"LocalCluster start ({args.workers} workers)", lambda: (
        lambda c: (c, distributed.Client(c)))(distributed.LocalCluster(
            n_workers=args.workers, threads_per_worker=1, processes=True, dashboard_address=":0")))
    try:
        timed("worker warm-up (compile / cache load)", lambda: client.run(
            warm_up, small, args.subset_radius, args.step))
        pathd, t_dist = timed(f"distributed, {args.workers} x 1 thread", lambda: correlate_sequence(
            frames, tmp / "dist", scheduler=client, **dic))
    finally:
        client.close()
        cluster.close()

    with xr.open_dataset(path1) as a, xr.open_dataset(pathn) as b, xr.open_dataset(pathd) as d:
        same = a.identical(d) and b.identical(d)
        ok = float(np.isfinite(d["u"].values).mean())
    print(f"distributed result identical to serial: {same}; correlated fraction {ok:.3f}")
    print(f"ratio serial(1 thread) / distributed      = {t_serial1 / t_dist:.2f}")
    print(f"ratio serial(all threads) / distributed   = {t_serialn / t_dist:.2f}")
    print(f"ratio incl. cluster start, 1-thread serial = {t_serial1 / (t_dist + t_start):.2f}")
    print(f"load average after the run: {os.getloadavg()[0]:.1f} (other processes share the "
          "cores; a ratio near 1 with serial(all threads) ~ serial(1 thread) means no core was free)")


if __name__ == "__main__":
    main()
