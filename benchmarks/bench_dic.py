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
excluded by a warm-up run). The methods run interleaved, every method once per round
(``--rounds``, default 3); the rate is the median over rounds, each ratio the median
of the ratios within a round, both with their smallest–largest. The load average
before and after goes into the JSON, and so does the process CPU time of each
method: its per-CPU-second rate depends much less on other load. Prints the README's
table and writes ``benchmarks/results/dic_bench.json``.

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


CPU_TIMES: dict[str, list[float]] = {}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=1024)
    parser.add_argument("--radius", type=int, default=20)
    parser.add_argument("--step", type=int, default=3)
    parser.add_argument("--pcc-sample", type=int, default=1500)
    parser.add_argument("--rounds", type=int, default=3)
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
    threads = numba.get_num_threads()
    cold = correlate(ref, cur, r, step)  # the warm start's guess (the previous pair)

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

    def ilk():
        return optical_flow_ilk(ref_f, cur_f, radius=r, num_warp=10, gaussian=False, prefilter=False)

    methods = {
        "dic_cold_parallel": lambda: correlate(ref, cur, r, step, parallel=True),
        "dic_cold_serial": lambda: correlate(ref, cur, r, step, parallel=False),
        "dic_cold_parallel_second_order": lambda: correlate(ref, cur, r, step, parallel=True,
                                                            shape_order=2),
        "dic_warm_parallel": lambda: correlate(ref, cur, r, step, parallel=True,
                                               initial_guess=cold),
        "dic_warm_serial": lambda: correlate(ref, cur, r, step, parallel=False,
                                             initial_guess=cold),
        "skimage_phase_cross_correlation": lambda: pcc("phase"),
        "skimage_cross_correlation_unnormalised": lambda: pcc(None),
        "skimage_optical_flow_ilk": ilk,
    }
    # interleaved rounds: every method once per round, so that a change of the
    # machine's load hits all of them alike; ratios are taken within a round
    walls = {label: [] for label in methods}
    outputs = {}
    for k in range(args.rounds):
        for label, fn in methods.items():
            c0 = time.process_time()
            t0 = time.perf_counter()
            outputs[label] = fn()
            walls[label].append(time.perf_counter() - t0)
            CPU_TIMES.setdefault(label, []).append(time.process_time() - c0)
        print(f"round {k + 1}: load {os.getloadavg()[0]:.2f}", flush=True)

    results = {}
    for label in methods:
        wall = float(np.median(walls[label]))
        out = outputs[label]
        if label.startswith("dic"):
            X, Y = np.meshgrid(out.x.values, out.y.values)
            tu, tv = truth(X, Y, n)
            n_ok = int(out.converged.sum())
            results[label] = {
                "subsets": n_ok, "grid_points": int(out.u.size),
                "mean_iterations": float(out.iterations.where(out.converged == 1).mean()),
                **errors(out.u.values, out.v.values, tu, tv),
            }
        elif label == "skimage_optical_flow_ilk":
            X, Y = np.meshgrid(xs, ys)
            tu, tv = truth(X, Y, n)
            results[label] = {
                "subsets": int(X.size), "pixels_per_s": n * n / wall,
                "note": "dense per-pixel field, read at the DIC grid",
                **errors(out[1][np.ix_(ys, xs)], out[0][np.ix_(ys, xs)], tu, tv),
            }
        else:
            tu, tv = truth(xs[ix].astype(float), ys[iy].astype(float), n)
            # the shift registers the moving patch onto the reference: displacement = −shift
            results[label] = {
                "subsets": int(pick.size), "upsample_factor": 100,
                "normalization": "phase" if "phase" in label else "None",
                "note": "41 x 41 square patch around each sampled grid point",
                **errors(-out[:, 1], -out[:, 0], tu, tv),
            }
        rates = results[label]["subsets"] / np.array(walls[label])
        results[label].update(wall_s=wall, wall_s_rounds=walls[label],
                              subsets_per_s=results[label]["subsets"] / wall,
                              subsets_per_s_min_max=[float(rates.min()), float(rates.max())])

    def per_round_ratio(label, base):
        """Median and range over rounds of the rate ratio label / base."""
        ratio = (np.array(walls[base]) / results[base]["subsets"]) / (
            np.array(walls[label]) / results[label]["subsets"])
        return float(np.median(ratio)), float(ratio.min()), float(ratio.max())

    print(f"{n} x {n} px, radius {r} px, step {step} px, {threads} numba threads, "
          f"{os.cpu_count()} CPUs")
    print(f"{args.rounds} interleaved rounds; subsets/s median (min–max); ratios of the rates "
          "within a round, median (min–max)")
    print("| method | subsets/s | vs phase correlation | vs optical_flow_ilk | RMS u [px] "
          "| RMS v [px] | per CPU-s |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for label, row in results.items():
        row["cpu_s"] = float(np.median(CPU_TIMES[label]))
        row["subsets_per_cpu_s"] = row["subsets"] / row["cpu_s"]
        row["ratio_vs_phase_cross_correlation"] = per_round_ratio(
            label, "skimage_phase_cross_correlation")
        row["ratio_vs_optical_flow_ilk"] = per_round_ratio(label, "skimage_optical_flow_ilk")
        lo, hi = row["subsets_per_s_min_max"]
        rp, ri = row["ratio_vs_phase_cross_correlation"], row["ratio_vs_optical_flow_ilk"]
        print(f"| {label} | {row['subsets_per_s']:.0f} ({lo:.0f}–{hi:.0f}) | "
              f"{rp[0]:.1f}× ({rp[1]:.1f}–{rp[2]:.1f}) | {ri[0]:.2f}× ({ri[1]:.2f}–{ri[2]:.2f}) | "
              f"{row['rms_u_px']:.4f} | {row['rms_v_px']:.4f} | {row['subsets_per_cpu_s']:.0f} |")
    par = per_round_ratio("dic_cold_parallel", "dic_cold_serial")
    warm = per_round_ratio("dic_warm_parallel", "dic_warm_serial")
    print(f"parallel / serial rate, same rounds: cold {par[0]:.2f}× ({par[1]:.2f}–{par[2]:.2f}), "
          f"warm {warm[0]:.2f}× ({warm[1]:.2f}–{warm[2]:.2f})")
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
