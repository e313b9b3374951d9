"""Bias, noise and speed of bicubic against quintic B-spline interpolation in the DIC.

    python benchmarks/dic_interpolation.py [--rounds 3] [--size 300]

Images: Gaussian speckles of radius σ = 1, 1.5, 2, 3, 4 px (density 0.1/σ² per px²,
so the fill factor is the same at every size), rendered by
:func:`pde_granular.virtual.render_speckles`, which integrates each spot over the
pixel area in closed form (erf differences) at its shifted centre: no image is
interpolated, so the truth does not depend on either spline. The deformed image is
the reference with every speckle moved by (0.35, −0.25) px. Two cases: noise-free
(float images) and noisy (Gaussian noise of 1 % of full scale on both images, then
8-bit quantisation).

``correlate`` with radius-20 circular subsets, step 6 px, affine shape functions,
warm start (every subset solved at once, the frame-to-frame case), one thread. Per
case: bias of u and v (mean error) [px], RMS of the error about the truth [px], the
standard deviation about the mean (noise) [px], and subsets per CPU second (process
CPU time: one thread, so waiting for a core on a shared machine is not counted),
bicubic and quintic interleaved over ``--rounds`` rounds (median; the ratio
quintic/bicubic of the time is the median of the per-round ratios). The load average
is printed beside.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from pde_granular.virtual import render_speckles, speckle_pattern
from trackers.dic import correlate

SHIFT = (0.35, -0.25)
SIGMAS = (1.0, 1.5, 2.0, 3.0, 4.0)
ORDERS = ("bicubic", "quintic")


def images(sigma: float, size: int, noisy: bool, seed: int = 16):
    pattern = speckle_pattern((size, size), density=0.1 / sigma**2, sigma=sigma,
                              amplitude=(0.4, 0.8), seed=seed)
    kw = dict(noise=0.01, bit_depth=8) if noisy else {}
    ref = render_speckles(pattern, (size, size), seed=seed + 1, **kw)
    moved = render_speckles(pattern, (size, size), displacement=SHIFT, seed=seed + 2, **kw)
    return ref, moved


def errors(result) -> tuple[float, float, float, float]:
    du = result.u.values - SHIFT[0]
    dv = result.v.values - SHIFT[1]
    ok = np.isfinite(du) & np.isfinite(dv)
    du, dv = du[ok], dv[ok]
    rms = float(np.sqrt(np.mean(du**2 + dv**2)))
    noise = float(np.sqrt(np.var(du) + np.var(dv)))
    return float(du.mean()), float(dv.mean()), rms, noise


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--size", type=int, default=300)
    args = parser.parse_args(argv)
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    rows = []
    for noisy in (False, True):
        for sigma in SIGMAS:
            ref, moved = images(sigma, args.size, noisy)
            kw = dict(subset_radius=20, step=6, initial_guess=SHIFT, parallel=False)
            res = {o: correlate(ref, moved, interpolation=o, **kw) for o in ORDERS}  # compile
            n = int(np.isfinite(res["bicubic"].u.values).sum())
            times = {o: [] for o in ORDERS}
            for _ in range(args.rounds):
                for o in ORDERS:
                    t0 = time.process_time()
                    correlate(ref, moved, interpolation=o, **kw)
                    times[o].append(time.process_time() - t0)
            ratio = np.median(np.array(times["quintic"]) / np.array(times["bicubic"]))
            for o in ORDERS:
                bu, bv, rms, noise = errors(res[o])
                rate = n / np.median(times[o])
                rows.append((noisy, sigma, o, bu, bv, rms, noise, rate, ratio))
            print(f"σ = {sigma} px, {'noisy' if noisy else 'noise-free'} done; load "
                  f"{os.getloadavg()[0]:.2f}", flush=True)
    print("\n| images | speckle σ [px] | interpolation | bias u [px] | bias v [px] | RMS [px] "
          "| noise [px] | subsets per CPU-s | time quintic / bicubic |")
    print("|---|---:|---|---:|---:|---:|---:|---:|---:|")
    for noisy, sigma, o, bu, bv, rms, noise, rate, ratio in rows:
        print(f"| {'1 % noise, 8 bit' if noisy else 'noise-free'} | {sigma:g} | {o} | {bu:+.5f} | "
              f"{bv:+.5f} | {rms:.5f} | {noise:.5f} | {rate:,.0f} | "
              f"{ratio:.2f} |".replace(",", " "))
    print(f"\nload average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
