"""Speed and accuracy of the DIC engine against scikit-image, measured in one run.

Two 1024 × 1024 8-bit speckle frames with 1 % noise and a known smooth motion
(translation + 0.2 % strain + 0.1 % rotation-like shear) are correlated with

* ``trackers.dic.correlate`` (radius-20 circular subsets on a 3 px grid, the paper's
  setting): cold start (FFT seeds + reliability-guided propagation) and warm start
  (previous result as initial guess, the frame-to-frame case), on all cores and on one,
  and the quadratic (second-order) shape function;
* ``skimage.registration.phase_cross_correlation`` per 41 × 41 subset with
  ``upsample_factor=100``, with its default phase normalisation and without it
  (on a random sample of the grid points: it is slow);
* ``skimage.registration.optical_flow_ilk`` (dense iterative Lucas–Kanade, window
  radius 20), read at the same grid points.

Rates are subsets per second (grid points with a result / wall time, compilation
excluded by a warm-up run; the best of three runs for the DIC engine, whose runs are
short, so that load from other processes on the machine distorts less). The load
average before and after goes into the JSON, and so does the process CPU time of
each method: its per-CPU-second rate depends much less on other load. Prints a table
with ratios against each baseline and writes ``benchmarks/results/dic_bench.json``.

Run: ``/work/venv/bin/python benchmarks/bench_dic.py [--size 1024]``
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numba
import numpy as np

from pde_granular.virtual import render_speckles, speckle_pattern
from trackers.dic import correlate


def truth(x, y, size):
    c = size / 2
    return (
        0.3 + 0.002 * (x - c) - 0.001 * (y - c),
        -0.2 + 0.001 * (x - c) + 0.0005 * (y - c),
    )


def errors(u, v, tu, tv):
    eu = u - tu
    ev = v - tv
    ok = np.isfinite(eu) & np.isfinite(ev)
    return {
        "bias_u_px": float(np.mean(eu[ok])),
        "bias_v_px": float(np.mean(ev[ok])),
        "rms_u_px": float(np.sqrt(np.mean(eu[ok] ** 2))),
        "rms_v_px": float(np.sqrt(np.mean(ev[ok] ** 2))),
        "valid_fraction": float(ok.mean()),
    }


CPU_TIMES: dict[str, float] = {}


def timed(fn, repeat=1, label=None):
    """Best wall time of ``repeat`` runs; the CPU time of that run goes to CPU_TIMES."""
    best = np.inf
    out = None
    for _ in range(repeat):
        c0 = time.process_time()
        t0 = time.perf_counter()
        out = fn()
        wall = time.perf_counter() - t0
        if wall < best:
            best = wall
            if label is not None:
                CPU_TIMES[label] = time.process_time() - c0
    return best, out


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=1024)
    parser.add_argument("--radius", type=int, default=20)
    parser.add_argument("--step", type=int, default=3)
    parser.add_argument("--pcc-sample", type=int, default=1500)
    parser.add_argument("--output", default=str(Path(__file__).parent / "results" / "dic_bench.json"))
    args = parser.parse_args()
    from skimage.registration import optical_flow_ilk, phase_cross_correlation

    n, r, step = args.size, args.radius, args.step
    pat = speckle_pattern((n, n), seed=1)
    ref = render_speckles(pat, (n, n), bit_depth=8, noise=0.01, seed=2)
    cur = render_speckles(
        pat, (n, n), displacement=lambda x, y: truth(x, y, n), bit_depth=8, noise=0.01, seed=3
    )
    # speckle renderer speed (the virtual experiment renders 1024 x 1024 frames)
    render_speckles(pat, (64, 64))
    c0 = time.perf_counter()
    render_speckles(pat, (n, n), displacement=lambda x, y: truth(x, y, n), bit_depth=8,
                    noise=0.01, seed=4)
    render_s = time.perf_counter() - c0
    print(f"render one {n} x {n} frame ({len(pat)} speckles, erf pixel integrals): "
          f"{render_s * 1e3:.0f} ms")
    # warm-up: compile (or load from cache) every kernel on a small crop
    small = correlate(ref[:150, :150], cur[:150, :150], r, step)
    correlate(ref[:150, :150], cur[:150, :150], r, step, initial_guess=small)
    correlate(ref[:150, :150], cur[:150, :150], r, step, shape_order=2)

    load_before = os.getloadavg()[0]
    results = {}
    cold = None
    threads = numba.get_num_threads()
    for label, kwargs, parallel in (
        ("dic_cold_parallel", {}, True),
        ("dic_cold_serial", {}, False),
        ("dic_cold_parallel_second_order", {"shape_order": 2}, True),
    ):
        wall, res = timed(lambda: correlate(ref, cur, r, step, parallel=parallel, **kwargs), 3, label)
        cold = res if cold is None else cold
        X, Y = np.meshgrid(res.x.values, res.y.values)
        tu, tv = truth(X, Y, n)
        n_ok = int(res.converged.sum())
        results[label] = {
            "wall_s": wall, "subsets": n_ok, "grid_points": int(res.u.size),
            "subsets_per_s": n_ok / wall,
            "mean_iterations": float(res.iterations.where(res.converged == 1).mean()),
            **errors(res.u.values, res.v.values, tu, tv),
        }
    # the frame-to-frame case: the previous pair's field as the starting guess
    for label, parallel in (("dic_warm_parallel", True), ("dic_warm_serial", False)):
        wall, res = timed(
            lambda: correlate(ref, cur, r, step, parallel=parallel, initial_guess=cold), 3, label
        )
        X, Y = np.meshgrid(res.x.values, res.y.values)
        tu, tv = truth(X, Y, n)
        n_ok = int(res.converged.sum())
        results[label] = {
            "wall_s": wall, "subsets": n_ok, "grid_points": int(res.u.size),
            "subsets_per_s": n_ok / wall,
            "mean_iterations": float(res.iterations.where(res.converged == 1).mean()),
            **errors(res.u.values, res.v.values, tu, tv),
        }

    # scikit-image phase correlation per subset (square 2r+1 patches), sampled
    rng = np.random.default_rng(0)
    xs, ys = cold.x.values, cold.y.values
    pick = rng.choice(xs.size * ys.size, size=min(args.pcc_sample, xs.size * ys.size), replace=False)
    iy, ix = np.divmod(pick, xs.size)
    ref_f = ref.astype(float)
    cur_f = cur.astype(float)

    def pcc(normalization):
        out = np.empty((pick.size, 2))
        for i, (a, b) in enumerate(zip(iy, ix)):
            cy, cx = ys[a], xs[b]
            p0 = ref_f[cy - r : cy + r + 1, cx - r : cx + r + 1]
            p1 = cur_f[cy - r : cy + r + 1, cx - r : cx + r + 1]
            shift, _, _ = phase_cross_correlation(
                p0, p1, upsample_factor=100, normalization=normalization
            )
            out[i] = shift
        return out

    tu, tv = truth(xs[ix].astype(float), ys[iy].astype(float), n)
    for label, norm in (("skimage_phase_cross_correlation", "phase"),
                        ("skimage_cross_correlation_unnormalised", None)):
        wall, shifts = timed(lambda: pcc(norm), 1, label)
        # the shift registers the moving patch onto the reference: displacement = −shift
        results[label] = {
            "wall_s": wall, "subsets": int(pick.size), "subsets_per_s": pick.size / wall,
            "upsample_factor": 100, "normalization": str(norm),
            "note": "41 x 41 square patch around each sampled grid point",
            **errors(-shifts[:, 1], -shifts[:, 0], tu, tv),
        }

    def ilk():
        return optical_flow_ilk(ref_f, cur_f, radius=r, num_warp=10, gaussian=False, prefilter=False)

    wall, flow = timed(ilk, 1, "skimage_optical_flow_ilk")
    X, Y = np.meshgrid(xs, ys)
    tu, tv = truth(X, Y, n)
    fv = flow[0][np.ix_(ys, xs)]
    fu = flow[1][np.ix_(ys, xs)]
    results["skimage_optical_flow_ilk"] = {
        "wall_s": wall, "subsets": int(X.size), "subsets_per_s": X.size / wall,
        "pixels_per_s": n * n / wall, "note": "dense per-pixel field, read at the DIC grid",
        **errors(fu, fv, tu, tv),
    }

    base_pcc = results["skimage_phase_cross_correlation"]["subsets_per_s"]
    base_ilk = results["skimage_optical_flow_ilk"]["subsets_per_s"]
    print(f"{n} x {n} px, radius {r} px, step {step} px, {threads} numba threads, "
          f"{os.cpu_count()} CPUs")
    print(f"{'method':34s} {'subsets/s':>11s} {'vs PCC':>8s} {'vs ILK':>8s} "
          f"{'RMS u':>8s} {'RMS v':>8s} {'bias u':>9s} {'iter':>5s} {'per CPU-s':>10s}")
    for label, row in results.items():
        row["cpu_s"] = CPU_TIMES[label]
        row["subsets_per_cpu_s"] = row["subsets"] / row["cpu_s"]
    for label, row in results.items():
        row["ratio_vs_phase_cross_correlation"] = row["subsets_per_s"] / base_pcc
        row["ratio_vs_optical_flow_ilk"] = row["subsets_per_s"] / base_ilk
        print(f"{label:34s} {row['subsets_per_s']:11.0f} {row['ratio_vs_phase_cross_correlation']:8.1f} "
              f"{row['ratio_vs_optical_flow_ilk']:8.2f} {row['rms_u_px']:8.4f} {row['rms_v_px']:8.4f} "
              f"{row['bias_u_px']:+9.5f} {row.get('mean_iterations', float('nan')):5.2f} "
              f"{row['subsets_per_cpu_s']:10.0f}")
    par = results["dic_cold_parallel"]["subsets_per_s"]
    ser = results["dic_cold_serial"]["subsets_per_s"]
    print(f"parallel speed-up (cold): {par / ser:.2f}x; warm/cold: "
          f"{results['dic_warm_parallel']['subsets_per_s'] / par:.2f}x")
    meta = {
        "render_frame_s": render_s, "n_speckles": len(pat),
        "load_average_1min_before_after": [load_before, os.getloadavg()[0]],
        "image_size_px": n, "subset_radius_px": r, "step_px": step,
        "numba_threads": threads, "cpu_count": os.cpu_count(),
        "machine": platform.machine(), "python": platform.python_version(),
        "numba": numba.__version__, "noise": "8-bit, 1 % Gaussian",
        "motion": "u = 0.3 + 0.002 (x-c) - 0.001 (y-c), v = -0.2 + 0.001 (x-c) + 0.0005 (y-c)",
    }
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"meta": meta, "results": results}, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
