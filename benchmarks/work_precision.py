"""Work–precision of the pore-pressure time integrators (error against run time).

Two scenes on the paper's 350 × 160 grid (2 mm cells, D = 0.32 m²/s, p_in = 100 kPa,
frames of 1 ms):

(a) ``rigid``: the rigid 1-D medium, no channel; the reference is the exact solution of
    the semi-discrete system (eigen-decomposition of the 1-D operator, the field does
    not depend on y), checked against eq:analytic.
(b) ``fingers``: synthetic fingers growing from the inlet, a new mask every frame; the
    reference is ``scipy.sparse.linalg.expm_multiply`` on the augmented operator of
    :func:`pde_granular.operators.laplacian_system`, frame by frame, cross-checked
    against the exponential solver at tolerance 1e-12.

Measured for each method: max-norm error over all recorded frames relative to p_in,
and run time per 1 ms frame (median over repeats; py-pde's profiler splits compile
time from solver time, and compile time is reported separately). Expensive methods
run fewer frames (given in the table); their error is over the frames they ran.

Finally one simulated second (1000 frames) of the finger scene with the exponential
solver, single-threaded.

    python benchmarks/work_precision.py            # full run, about 10–15 min
    python benchmarks/work_precision.py --quick    # fewer frames and repeats

Writes ``benchmarks/results/work_precision.json`` and ``.png`` and prints a markdown
table.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import expm_multiply

import pde
from pde.trackers.base import TrackerBase
from pde_granular import HeleShawCell, analytic_pressure_1d
from pde_granular.operators import laplacian_system
from pde_granular.pdes import PorePressurePDE
from pde_granular.references.crank_nicolson import crank_nicolson_reference
import pde_granular.solvers  # noqa: F401 - registers solver='exponential'
from trackers import ChannelMaskTracker

RESULTS = Path(__file__).resolve().parent / "results"
P_IN = 1e5
D = 0.32
FRAME = 1e-3


# scenes ----------------------------------------------------------------------------
def growing_fingers(shape, n_frames: int, seed: int = 1) -> np.ndarray:
    """Masks ``[x, y]`` of branching fingers that advance from the inlet.

    Each tip moves one or two cells downstream per frame with a random lateral step
    and may split; fingers are two cells wide. The channel only grows.
    """
    rng = np.random.default_rng(seed)
    nx, ny = shape
    masks = np.zeros((n_frames, nx, ny), dtype=bool)
    current = np.zeros(shape, dtype=bool)
    tips = [(0, ny // 2), (0, ny // 4), (0, 3 * ny // 4)]
    for k in range(n_frames):
        grown = []
        for i, j in tips:
            i2 = min(i + int(rng.integers(0, 3)), nx - 3)
            j2 = int(np.clip(j + rng.integers(-1, 2), 1, ny - 2))
            current[i : i2 + 1, j2 - 1 : j2 + 1] = True
            grown.append((i2, j2))
            if rng.random() < 0.08 and len(tips) < 12:
                grown.append((i2, int(np.clip(j2 + rng.choice([-4, 4]), 1, ny - 2))))
        tips = grown
        masks[k] = current
    return masks


def expm_reference(cell, masks, initial=None) -> np.ndarray:
    """Exact semi-discrete pressure at the end of each frame (expm_multiply)."""
    P = np.zeros(cell.shape) if initial is None else initial.copy()
    out = np.empty((len(masks),) + cell.shape)
    for k, mask in enumerate(masks):
        P[mask] = P_IN
        A, b = laplacian_system(cell, mask, D, P_IN, 0.0)
        n = A.shape[0]
        aug = sp.bmat([[A, sp.csr_matrix(b.reshape(-1, 1))], [sp.csr_matrix((1, n)), None]])
        vec = expm_multiply(aug.tocsr() * FRAME, np.append(P.ravel(), 1.0))
        P = vec[:-1].reshape(cell.shape)
        P[mask] = P_IN
        out[k] = P
    return out


def rigid_reference(cell, n_frames: int) -> np.ndarray:
    """Exact semi-discrete solution without channel (y-independent, 1-D eigenbasis)."""
    nx, ny = cell.shape
    dx = cell.spacings[0]
    main = np.full(nx, -2.0)
    main[0] = main[-1] = -3.0  # Dirichlet faces: ghost = 2·face − P
    T = (np.diag(main) + np.diag(np.ones(nx - 1), 1) + np.diag(np.ones(nx - 1), -1)) * D / dx**2
    b = np.zeros(nx)
    b[0] = 2.0 * P_IN * D / dx**2
    steady = np.linalg.solve(T, -b)
    lam, vec = np.linalg.eigh(T)
    coef = vec.T @ (0.0 - steady)
    out = np.empty((n_frames, nx, ny))
    for k in range(n_frames):
        t = (k + 1) * FRAME
        out[k] = (steady + vec @ (np.exp(lam * t) * coef))[:, None]
    return out


# runners ---------------------------------------------------------------------------
class _Recorder(TrackerBase):
    """Copies the state at every frame end, before the next mask is applied."""

    def __init__(self):
        super().__init__(interrupts=FRAME)
        self.frames: list[np.ndarray] = []

    def handle(self, field, t):
        if t > 0.5 * FRAME:
            self.frames.append(field.data.copy())


def run_pypde(cell, masks, solver, dt, **kwargs):
    """One py-pde run over len(masks) frames: frames, solver time, compile time."""
    eq = PorePressurePDE(cell, P_IN, D)
    state = eq.initial_state()
    rec = _Recorder()
    masker = ChannelMaskTracker(masks, FRAME, pde=eq)
    _, info = eq.solve(
        state, t_range=len(masks) * FRAME, dt=dt, solver=solver, tracker=[rec, masker],
        backend="numba", ret_info=True, **kwargs,
    )
    prof = info["controller"]["profiler"]
    return np.array(rec.frames), prof["solver"], prof["compilation"], info["solver"]


def run_cn(cell, masks):
    t0 = time.perf_counter()
    frames = crank_nicolson_reference(cell, P_IN, D, masks, FRAME, alpha=0.5)
    return frames, time.perf_counter() - t0, 0.0, {}


def measure(name, runner, ref, n_frames, repeats, params=""):
    times, compiles, err, info = [], [], None, {}
    for _ in range(repeats):
        try:
            frames, t_solve, t_compile, info = runner(n_frames)
        except Exception as exc:  # noqa: BLE001 - a failing method is a result too
            print(f"  {name} {params}: failed: {type(exc).__name__}: {exc}", flush=True)
            return dict(method=name, params=params, frames=n_frames, failed=str(exc)[:300])
        if len(frames) != n_frames:
            raise RuntimeError(f"{name}: recorded {len(frames)} frames, expected {n_frames}")
        err = float(np.abs(frames - ref[:n_frames]).max() / P_IN) if np.all(np.isfinite(frames)) else float("inf")
        bounded = bool(np.all(frames >= -1e-9 * P_IN) and np.all(frames <= P_IN * (1 + 1e-9)))
        times.append(t_solve)
        compiles.append(t_compile)
    t = statistics.median(times)
    row = dict(
        method=name, params=params, frames=n_frames, error=err, bounded=bounded,
        time_per_frame=t / n_frames, time_total=t, compile=statistics.median(compiles),
        repeats=repeats, times=times,
    )
    extra = {k: info.get(k) for k in ("rate_evaluations", "degree_max", "estimated_error",
                                      "estimated_error_sum", "steps") if k in info}
    row.update({k: (float(v) if isinstance(v, (np.floating, float)) else v) for k, v in extra.items()})
    print(f"  {name:28s} {params:22s} frames={n_frames:3d} err={err:.2e} "
          f"t/frame={1e3 * t / n_frames:9.3f} ms compile={row['compile']:.1f} s", flush=True)
    return row


def scene_rows(scene, cell, masks, ref, args):
    n = len(masks)
    n_slow = args.slow_frames
    rows = []
    R = args.repeats

    def pp(solver, dt, **kw):
        return lambda k: run_pypde(cell, masks[:k], solver, dt, **kw)

    for tol in args.tolerances:
        rows.append(measure("exponential", _exp_runner(cell, masks, tol), ref, n, R, f"tol={tol:g}"))
    rows.append(measure("exponential (2 threads)", _exp_runner(cell, masks, 1e-6, parallel=True),
                        ref, n, R, "tol=1e-06"))
    rows.append(measure("exponential uniformization", _exp_runner(cell, masks, 1e-6, method="uniformization"),
                        ref, n_slow, R, "tol=1e-06"))
    for dt in (2.5e-6, 1e-6, 5e-7):
        k = n if dt >= 1e-6 else n_slow
        rows.append(measure("py-pde euler", pp("euler", dt), ref, k, R, f"dt={dt:g}"))
    rows.append(measure("py-pde euler", pp("euler", 4e-6), ref, n_slow, 1, "dt=4e-06 (unstable)"))
    for tol in (1e-4, 1e-6):
        rows.append(measure("py-pde runge-kutta", pp("runge-kutta", 1e-6, tolerance=tol),
                            ref, n_slow, R, f"adaptive tol={tol:g}"))
    rows.append(measure("py-pde implicit", pp("implicit", 1e-6, maxerror=1e-6 * P_IN),
                        ref, max(2, n_slow // 3), R, "dt=1e-06"))
    rows.append(measure("py-pde implicit", pp("implicit", 5e-6, maxerror=1e-6 * P_IN),
                        ref, 1, 1, "dt=5e-06"))
    rows.append(measure("py-pde crank-nicolson", pp("crank-nicolson", 2.5e-6, maxerror=1e-6 * P_IN),
                        ref, max(2, n_slow // 3), R, "dt=2.5e-06"))
    rows.append(measure("py-pde scipy", pp("scipy", 1e-6), ref, max(2, n_slow // 3), R, "RK45 default"))
    rows.append(measure("paper CN alpha=1/2 (scipy)", lambda k: run_cn(cell, masks[:k]),
                        ref, n_slow, R, "dt=6.25e-06"))
    for row in rows:
        row["scene"] = scene
    return rows


def _exp_runner(cell, masks, tol, **kw):
    def run(k):
        return run_pypde(cell, masks[:k], "exponential", None, tolerance=tol, **kw)
    return run


# main ------------------------------------------------------------------------------
def summarise(rows):
    """Speed-up of the exponential solver at error ≤ 1e-4 against the baselines."""
    out = {}
    for scene in sorted({r["scene"] for r in rows}):
        ok = [r for r in rows if r["scene"] == scene and "error" in r and np.isfinite(r["error"])]
        ours = [r for r in ok if r["method"] == "exponential" and r["error"] <= 1e-4]
        if not ours:
            continue
        best = min(ours, key=lambda r: r["time_per_frame"])
        builtin = [r for r in ok if r["method"].startswith("py-pde") and r["bounded"]
                   and r["error"] < 0.5]
        as_good = [r for r in builtin if r["error"] <= best["error"]]
        cn = [r for r in ok if r["method"].startswith("paper CN")]
        entry = dict(ours=f"{best['params']}", ours_error=best["error"],
                     ours_time_per_frame=best["time_per_frame"])
        if builtin:
            fastest = min(builtin, key=lambda r: r["time_per_frame"])
            entry["fastest_stable_builtin"] = f"{fastest['method']} {fastest['params']}"
            entry["fastest_stable_builtin_error"] = fastest["error"]
            entry["speedup_vs_fastest_stable_builtin"] = fastest["time_per_frame"] / best["time_per_frame"]
        if as_good:
            fastest = min(as_good, key=lambda r: r["time_per_frame"])
            entry["fastest_builtin_at_same_error"] = f"{fastest['method']} {fastest['params']}"
            entry["speedup_vs_builtin_at_same_error"] = fastest["time_per_frame"] / best["time_per_frame"]
        else:
            entry["fastest_builtin_at_same_error"] = None
        if cn:
            entry["paper_cn_error"] = cn[0]["error"]
            entry["speedup_vs_paper_cn"] = cn[0]["time_per_frame"] / best["time_per_frame"]
        out[scene] = entry
    return out


def markdown(rows):
    lines = ["| scene | method | parameters | frames | max error / p_in | time per frame [ms] | compile [s] |",
             "|---|---|---|---:|---:|---:|---:|"]
    for r in rows:
        if "failed" in r:
            lines.append(f"| {r['scene']} | {r['method']} | {r['params']} | {r['frames']} | failed | – | – |")
            continue
        err = "unbounded" if not np.isfinite(r["error"]) or r["error"] > 1 else f"{r['error']:.2e}"
        lines.append(
            f"| {r['scene']} | {r['method']} | {r['params']} | {r['frames']} | {err} | "
            f"{1e3 * r['time_per_frame']:.3g} | {r['compile']:.1f} |"
        )
    return "\n".join(lines)


def plot(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = sorted({r["scene"] for r in rows})
    fig, axes = plt.subplots(1, len(scenes), figsize=(6 * len(scenes), 4.8), squeeze=False)
    for ax, scene in zip(axes[0], scenes):
        groups: dict[str, list] = {}
        for r in rows:
            if r["scene"] == scene and "error" in r and np.isfinite(r["error"]) and r["error"] < 1:
                groups.setdefault(r["method"], []).append(r)
        for method, rs in groups.items():
            rs = sorted(rs, key=lambda r: r["time_per_frame"])
            ax.loglog([1e3 * r["time_per_frame"] for r in rs], [max(r["error"], 1e-16) for r in rs],
                      "o-" if len(rs) > 1 else "s", label=method)
        ax.axhline(1e-4, color="0.6", lw=0.8, ls="--")
        ax.set_xlabel("run time per 1 ms frame [ms]")
        ax.set_ylabel("max-norm error / p_in")
        ax.set_title(f"{scene}: 350 × 160 grid, D = 0.32 m²/s")
        ax.legend(fontsize=7)
        ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer frames and repeats")
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    quick = args.quick
    args.frames = 10 if quick else 50
    args.slow_frames = 3 if quick else 6
    args.repeats = 1 if quick else 3
    args.tolerances = [1e-2, 1e-3, 1e-4, 1e-6, 1e-8, 1e-10]
    args.output.mkdir(parents=True, exist_ok=True)

    cell = HeleShawCell()
    nx, ny = cell.shape
    t_start = time.perf_counter()
    rows, checks = [], {}

    print("(a) rigid medium, no channel", flush=True)
    ref_a = rigid_reference(cell, args.frames)
    masks_a = np.zeros((args.frames, nx, ny), dtype=bool)
    x = cell.x
    analytic = analytic_pressure_1d(x, args.frames * FRAME, cell.length, D, P_IN)
    checks["rigid_semidiscrete_vs_analytic"] = float(np.abs(ref_a[-1, :, 0] - analytic).max() / P_IN)
    print(f"  semi-discrete exact vs eq:analytic at t = {args.frames} ms: "
          f"{checks['rigid_semidiscrete_vs_analytic']:.2e} p_in (spatial error)", flush=True)
    rows += scene_rows("rigid", cell, masks_a, ref_a, args)

    print("(b) growing fingers, a new mask every frame", flush=True)
    masks_b = growing_fingers(cell.shape, args.frames)
    t0 = time.perf_counter()
    ref_b = expm_reference(cell, masks_b)
    checks["expm_reference_seconds"] = time.perf_counter() - t0
    tight, _, _, _ = run_pypde(cell, masks_b, "exponential", None, tolerance=1e-12)
    checks["expm_vs_exponential_1e-12"] = float(np.abs(tight - ref_b).max() / P_IN)
    checks["channel_fraction_last_frame"] = float(masks_b[-1].mean())
    print(f"  expm_multiply vs exponential(tol=1e-12): {checks['expm_vs_exponential_1e-12']:.2e} p_in",
          flush=True)
    rows += scene_rows("fingers", cell, masks_b, ref_b, args)

    print("one simulated second (1000 frames), exponential solver, one thread", flush=True)
    masks_s = growing_fingers(cell.shape, 100 if quick else 1000, seed=2)
    second = {}
    for tol in (1e-4, 1e-6):
        t0 = time.perf_counter()
        frames, t_solve, t_compile, info = run_pypde(cell, masks_s, "exponential", None, tolerance=tol)
        second[f"tol={tol:g}"] = dict(
            frames=len(masks_s), solver_seconds=t_solve, wall_seconds=time.perf_counter() - t0,
            compile_seconds=t_compile, rate_evaluations=info["rate_evaluations"],
            bounded=bool(frames.min() >= 0 and frames.max() <= P_IN),
        )
        print(f"  tol={tol:g}: {len(masks_s)} frames in {t_solve:.2f} s solver time "
              f"({second[f'tol={tol:g}']['wall_seconds']:.2f} s wall incl. trackers)", flush=True)

    summary = summarise(rows)
    result = dict(
        description="work-precision of pore-pressure integrators, see benchmarks/work_precision.py",
        machine=dict(platform=platform.platform(), python=sys.version.split()[0],
                     cpus=os.cpu_count(), numba_threads=int(os.environ.get("NUMBA_NUM_THREADS", os.cpu_count() or 1))),
        grid=list(cell.shape), spacing=cell.spacings, diffusivity=D, p_in=P_IN, frame_interval=FRAME,
        quick=quick, checks=checks, rows=rows, one_second=second, summary=summary,
        total_seconds=time.perf_counter() - t_start,
    )
    (args.output / "work_precision.json").write_text(json.dumps(result, indent=1, default=float))
    plot(rows, args.output / "work_precision.png")
    print()
    print(markdown(rows))
    print()
    for scene, entry in summary.items():
        print(f"{scene}: " + ", ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}"
                                       for k, v in entry.items()))
    print(f"total {result['total_seconds']:.0f} s")


if __name__ == "__main__":
    main()
