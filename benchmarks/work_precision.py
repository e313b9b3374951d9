"""Work–precision of the pore-pressure computation: total error against run time.

Default (``python benchmarks/work_precision.py``): the *total* error of a run (space
and time together) against a converged reference, over grid spacing × solver
tolerance, with its Pareto front; see :func:`total_error_study`. The defaults of the
scene files (grid, tolerance) are chosen from that front.

``--integrators``: the comparison of time integrators on one grid that this script
made before (below); it measures each integrator against the *same* spatial
discretisation, which is only the time part of the error.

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

    python benchmarks/work_precision.py --integrators          # about 10–15 min
    python benchmarks/work_precision.py --integrators --quick  # fewer frames and repeats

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

import pde
from pde.trackers.base import TrackerBase
from pde_granular import HeleShawCell, analytic_pressure_1d
from pde_granular.pdes import PorePressurePDE
from pde_granular.references.crank_nicolson import crank_nicolson_reference
from pde_granular.references.exact import exact_frames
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


# an RKL2 super-time-stepping prototype, to choose the method by measurement ---------
import numba as nb  # noqa: E402


@nb.njit(cache=True, boundscheck=False)
def _rkl2_stage(y1, y2, y0, l0, mask, out, mu, nu, mut, gat, tau_d, p_in, p_out, idx2, idy2):
    """out = μ y1 + ν y2 + (1−μ−ν) y0 + μ̃ τ L(y1) + γ̃ τ L(y0), L = D∇² off the mask."""
    nx, ny = y1.shape
    for i in range(nx):
        for j in range(ny):
            c = y1[i, j]
            if mask[i, j]:
                out[i, j] = c
                continue
            left = 2.0 * p_in - c if i == 0 else y1[i - 1, j]
            right = 2.0 * p_out - c if i == nx - 1 else y1[i + 1, j]
            down = c if j == 0 else y1[i, j - 1]
            up = c if j == ny - 1 else y1[i, j + 1]
            lap = (left - 2.0 * c + right) * idx2 + (down - 2.0 * c + up) * idy2
            out[i, j] = (mu * c + nu * y2[i, j] + (1.0 - mu - nu) * y0[i, j]
                         + mut * tau_d * lap + gat * tau_d * l0[i, j])


def rkl2_frames(cell, masks, substeps: int):
    """RKL2 (Meyer, Balsara & Aslam 2014) with ``substeps`` equal steps per frame.

    Stages per step from the stability bound ``(s² + s − 2)/4 ≥ τ ρ / 2``. Returns the
    frames, wall time, 0 (compile), CPU time and the number of stencil sweeps.
    """
    nx, ny = cell.shape
    dx, dy = cell.spacings
    idx2, idy2 = 1 / dx**2, 1 / dy**2
    rho = 4 * D * (idx2 + idy2)
    tau = FRAME / substeps
    s = int(np.ceil((-1 + np.sqrt(1 + 4 * (2 + 2 * rho * tau * 1.02))) / 2))
    s = max(s, 2)
    b = np.empty(s + 1)
    b[:3] = 1 / 3
    for j in range(2, s + 1):
        b[j] = (j * j + j - 2) / (2 * j * (j + 1))
    a = 1 - b
    w1 = 4 / (s * s + s - 2)
    P = np.zeros(cell.shape)
    zeros = np.zeros(cell.shape)
    y0, y1, y2, l0, out = (np.empty(cell.shape) for _ in range(5))
    frames, sweeps = [], 0
    t0, c0 = time.perf_counter(), time.process_time()
    for mask in masks:
        P[mask] = P_IN
        for _ in range(substeps):
            y0[...] = P
            # L(y0) through a stage with μ = 1, ν = 0, μ̃ τ = 1: out = y0 + L(y0)
            _rkl2_stage(y0, zeros, y0, zeros, mask, l0, 1.0, 0.0, 1.0, 0.0, D, P_IN, 0.0, idx2, idy2)
            l0 -= y0
            l0 /= D  # ∇²y0 (zero on the mask)
            y2[...] = y0
            y1[...] = y0 + b[1] * w1 * tau * D * l0
            sweeps += 1
            for j in range(2, s + 1):
                mu = (2 * j - 1) / j * b[j] / b[j - 1]
                nu = -(j - 1) / j * b[j] / b[j - 2]
                mut = mu * w1
                gat = -a[j - 1] * mut
                _rkl2_stage(y1, y2, y0, l0, mask, out, mu, nu, mut, gat, tau * D,
                            P_IN, 0.0, idx2, idy2)
                y2, y1, out = y1, out, y2
                sweeps += 1
            P[...] = y1
        P[mask] = P_IN
        frames.append(P.copy())
    return (np.array(frames), time.perf_counter() - t0, 0.0, time.process_time() - c0,
            {"rate_evaluations": sweeps, "stages": s})


# runners ---------------------------------------------------------------------------
class _Recorder(TrackerBase):
    """Copies the state at every frame end, before the next mask is applied.

    Also notes the process CPU time at the first and the last interrupt: their
    difference is the run without compilation, and unlike wall time it hardly
    depends on what else the machine is doing.
    """

    def __init__(self):
        super().__init__(interrupts=FRAME)
        self.frames: list[np.ndarray] = []
        self.cpu: list[float] = []

    def handle(self, field, t):
        self.cpu.append(time.process_time())
        if t > 0.5 * FRAME:
            self.frames.append(field.data.copy())


def run_pypde(cell, masks, solver, dt, threads=1, **kwargs):
    """One py-pde run over len(masks) frames with ``threads`` numba threads.

    One thread by default: the PDE's own rate kernel is compiled with ``parallel=True``
    on this grid, and on a machine whose two cores are shared its threads spend their
    time waiting for each other; one thread is the fair single-core comparison.
    Returns frames, solver wall time, compile time, CPU time and the solver info.
    """
    nb.set_num_threads(threads)
    try:
        return _run_pypde(cell, masks, solver, dt, **kwargs)
    finally:
        nb.set_num_threads(nb.config.NUMBA_NUM_THREADS)


def _run_pypde(cell, masks, solver, dt, **kwargs):
    eq = PorePressurePDE(cell, P_IN, D)
    state = eq.initial_state()
    rec = _Recorder()
    masker = ChannelMaskTracker(masks, FRAME, pde=eq)
    _, info = eq.solve(
        state, t_range=len(masks) * FRAME, dt=dt, solver=solver, tracker=[rec, masker],
        backend="numba", ret_info=True, **kwargs,
    )
    prof = info["controller"]["profiler"]
    cpu = rec.cpu[-1] - rec.cpu[0]
    return np.array(rec.frames), prof["solver"], prof["compilation"], cpu, info["solver"]


def run_cn(cell, masks):
    t0, c0 = time.perf_counter(), time.process_time()
    frames = crank_nicolson_reference(cell, P_IN, D, masks, FRAME, alpha=0.5)
    return frames, time.perf_counter() - t0, 0.0, time.process_time() - c0, {}


def measure(name, runner, ref, n_frames, repeats, params=""):
    walls, cpus, compiles, err, info = [], [], [], None, {}
    for _ in range(repeats):
        try:
            frames, t_solve, t_compile, t_cpu, info = runner(n_frames)
        except Exception as exc:  # noqa: BLE001 - a failing method is a result too
            print(f"  {name:28s} {params:22s} failed: {type(exc).__name__}: {exc}", flush=True)
            return dict(method=name, params=params, frames=n_frames, failed=str(exc)[:300])
        if len(frames) != n_frames:
            raise RuntimeError(f"{name}: recorded {len(frames)} frames, expected {n_frames}")
        finite = bool(np.all(np.isfinite(frames)))
        err = float(np.abs(frames - ref[:n_frames]).max() / P_IN) if finite else float("inf")
        bounded = finite and bool(frames.min() >= -1e-9 * P_IN and frames.max() <= P_IN * (1 + 1e-9))
        walls.append(t_solve)
        cpus.append(t_cpu)
        compiles.append(t_compile)
    row = dict(
        method=name, params=params, frames=n_frames, error=err, bounded=bounded,
        stable="unstable" not in params,
        cpu_per_frame=statistics.median(cpus) / n_frames,
        wall_per_frame=statistics.median(walls) / n_frames,
        compile=statistics.median(compiles), repeats=repeats, cpu_times=cpus, wall_times=walls,
    )
    for key in ("rate_evaluations", "degree_max", "estimated_error", "estimated_error_sum", "steps",
                "stages"):
        if key in info:
            value = info[key]
            row[key] = float(value) if isinstance(value, (float, np.floating)) else value
    print(f"  {name:28s} {params:22s} frames={n_frames:3d} err={err:.2e} "
          f"cpu/frame={1e3 * row['cpu_per_frame']:9.3f} ms wall/frame={1e3 * row['wall_per_frame']:9.3f} ms "
          f"compile={row['compile']:.1f} s", flush=True)
    return row


def scene_rows(scene, cell, masks, ref, args):
    """All methods on one scene; (frames, repeats) are budgeted by cost."""
    n = len(masks)
    quick = args.quick
    few = 2 if quick else 3
    R = 1 if quick else 3

    def pp(solver, dt, **kw):
        return lambda k: run_pypde(cell, masks[:k], solver, dt, **kw)

    plan = []
    for tol in args.tolerances:
        plan.append(("exponential", pp("exponential", None, tolerance=tol), n, 2 * R - 1 if not quick else 1, f"tol={tol:g}"))
    plan += [
        ("exponential (2 threads)", pp("exponential", None, tolerance=1e-6, parallel=True, threads=2),
         n, R, "tol=1e-06"),
        ("py-pde euler (2 threads)", pp("euler", 2.5e-6, threads=2), min(n, 5), 1, "dt=2.5e-06"),
        ("exponential uniformization", pp("exponential", None, tolerance=1e-6, method="uniformization"),
         min(n, 10), R, "tol=1e-06"),
        ("py-pde euler", pp("euler", 2.5e-6), min(n, 5 if quick else 20), R, "dt=2.5e-06"),
        ("py-pde euler", pp("euler", 1e-6), min(n, 5), 1, "dt=1e-06"),
        ("py-pde euler", pp("euler", 5e-7), few, 1, "dt=5e-07"),
        ("py-pde euler", pp("euler", 4e-6), few, 1, "dt=4e-06 (unstable)"),
        ("py-pde runge-kutta", pp("runge-kutta", 1e-6, tolerance=1e-4), 2, 1, "adaptive tol=1e-04"),
        ("py-pde implicit", pp("implicit", 1e-6, maxerror=1e-6 * P_IN), 2, 1, "dt=1e-06"),
        ("py-pde implicit", pp("implicit", 5e-6, maxerror=1e-6 * P_IN), 1, 1, "dt=5e-06"),
        ("py-pde crank-nicolson", pp("crank-nicolson", 2.5e-6, maxerror=1e-6 * P_IN), 2, 1, "dt=2.5e-06"),
        ("py-pde scipy", pp("scipy", 1e-6), 2, 1, "RK45 default"),
        *[("RKL2 prototype (numba)", (lambda sub: lambda k: rkl2_frames(cell, masks[:k], sub))(sub),
           min(n, 10), 1, f"{sub} steps/frame") for sub in (1, 4, 16, 32, 64)],
        ("paper CN alpha=1/2 (scipy)", lambda k: run_cn(cell, masks[:k]), min(n, 3 if quick else 6), R,
         "dt=6.25e-06"),
    ]
    rows = [measure(name, runner, ref, k, reps, params) for name, runner, k, reps, params in plan]
    for row in rows:
        row["scene"] = scene
    return rows


# main ------------------------------------------------------------------------------
def summarise(rows):
    """Speed-ups of the exponential solver against the baselines, per scene.

    Two choices of "ours": the run at ``tolerance=1e-4`` and the cheapest run whose
    measured error is at most 1e-4 p_in. Ratios are given for CPU time (robust on a
    shared machine) and wall time.
    """
    out = {}
    for scene in sorted({r["scene"] for r in rows}):
        ok = [r for r in rows if r["scene"] == scene and "error" in r and np.isfinite(r["error"])]
        exp_rows = [r for r in ok if r["method"] == "exponential" and r["error"] <= 1e-4]
        choices = {
            "at_tol_1e-4": [r for r in exp_rows if r["params"] == "tol=0.0001"],
            "cheapest_below_1e-4": sorted(exp_rows, key=lambda r: r["cpu_per_frame"])[:1],
        }
        builtin = [r for r in ok if r["method"].startswith("py-pde") and r["stable"] and r["bounded"]]
        cn = [r for r in ok if r["method"].startswith("paper CN")]
        out[scene] = {}
        for label, chosen in choices.items():
            if not chosen:
                continue
            best = chosen[0]
            entry = dict(ours=f"exponential {best['params']}", ours_error=best["error"],
                         ours_cpu_ms_per_frame=1e3 * best["cpu_per_frame"],
                         ours_wall_ms_per_frame=1e3 * best["wall_per_frame"])

            def ratios(prefix, other, entry=entry, best=best):
                entry[prefix] = f"{other['method']} {other['params']}"
                entry[prefix + "_error"] = other["error"]
                entry[prefix + "_speedup_cpu"] = other["cpu_per_frame"] / best["cpu_per_frame"]
                entry[prefix + "_speedup_wall"] = other["wall_per_frame"] / best["wall_per_frame"]

            if builtin:
                ratios("fastest_stable_builtin", min(builtin, key=lambda r: r["cpu_per_frame"]))
            as_good = [r for r in builtin if r["error"] <= best["error"]]
            if as_good:
                ratios("fastest_builtin_at_same_or_better_error",
                       min(as_good, key=lambda r: r["cpu_per_frame"]))
            below = [r for r in builtin if r["error"] <= 1e-4]
            if below:
                ratios("fastest_builtin_below_1e-4", min(below, key=lambda r: r["cpu_per_frame"]))
            if cn:
                ratios("paper_cn", cn[0])
            out[scene][label] = entry
    return out


def markdown(rows):
    lines = ["| scene | method | parameters | frames | max error / p_in | CPU per frame [ms] "
             "| wall per frame [ms] | compile [s] |",
             "|---|---|---|---:|---:|---:|---:|---:|"]
    for r in rows:
        if "failed" in r:
            lines.append(f"| {r['scene']} | {r['method']} | {r['params']} | {r['frames']} | "
                         "failed (did not converge) | – | – | – |")
            continue
        err = "unbounded" if not np.isfinite(r["error"]) or r["error"] > 1 else f"{r['error']:.2e}"
        if r["error"] <= 1 and not r["bounded"]:
            err += " (left [0, p_in])"
        lines.append(
            f"| {r['scene']} | {r['method']} | {r['params']} | {r['frames']} | {err} | "
            f"{1e3 * r['cpu_per_frame']:.3g} | {1e3 * r['wall_per_frame']:.3g} | {r['compile']:.1f} |"
        )
    return "\n".join(lines)


def plot(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = sorted({r["scene"] for r in rows})
    fig, axes = plt.subplots(1, len(scenes), figsize=(6.5 * len(scenes), 5), squeeze=False)
    for ax, scene in zip(axes[0], scenes):
        groups: dict[str, list] = {}
        for r in rows:
            if (r["scene"] == scene and "error" in r and np.isfinite(r["error"]) and r["error"] < 1
                    and r.get("stable", True)):
                groups.setdefault(r["method"], []).append(r)
        for method, rs in groups.items():
            # rows are in parameter order (tolerance, step count): join them that way
            ax.loglog([1e3 * r["cpu_per_frame"] for r in rs], [max(r["error"], 1e-16) for r in rs],
                      "o-" if len(rs) > 1 else "s", label=method)
        ax.axhline(1e-4, color="0.6", lw=0.8, ls="--")
        ax.set_xlabel("CPU time per 1 ms frame [ms]")
        ax.set_ylabel("max-norm error / p_in")
        title = "rigid medium" if scene == "rigid" else "growing fingers, new mask every frame"
        ax.set_title(f"{title}\n350 × 160 grid, D = 0.32 m²/s", fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=4, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.14, 1, 1))
    fig.savefig(path, dpi=120)


# total error over spacing × tolerance ----------------------------------------------
TOTAL_LENGTH, TOTAL_WIDTH = 0.2, 0.16  # m: the inlet part of the paper's cell
TOTAL_PIXEL = 0.5e-3  # m/px of the channel image (the paper's camera: 0.7 mm/px)
TOTAL_FRAMES = 10
TOTAL_SPACINGS = (5e-3, 4e-3, 2.5e-3, 2e-3, 1.25e-3, 1e-3)
TOTAL_TOLERANCES = (1e-2, 1e-3, 1e-4, 1e-6)


def finger_images(n_frames: int = TOTAL_FRAMES, seed: int = 3) -> np.ndarray:
    """Channel images ``[frame, row, col]`` of three curved fingers growing from the inlet.

    Drawn at the camera's resolution with edges that follow no grid: each finger is a
    band of slowly varying width around a wavy centre line, and grows by 6–10 mm per
    frame.
    """
    rng = np.random.default_rng(seed)
    rows, cols = int(round(TOTAL_WIDTH / TOTAL_PIXEL)), int(round(TOTAL_LENGTH / TOTAL_PIXEL))
    x = (np.arange(cols) + 0.5) * TOTAL_PIXEL
    y = (np.arange(rows) + 0.5) * TOTAL_PIXEL
    images = np.zeros((n_frames, rows, cols), dtype=bool)
    fingers = []
    for y0 in (0.045, 0.083, 0.118):
        fingers.append(dict(y0=y0 + rng.uniform(-3e-3, 3e-3), amp=rng.uniform(2e-3, 6e-3),
                            k=rng.uniform(30, 60), half=rng.uniform(3e-3, 5.5e-3),
                            speed=rng.uniform(6e-3, 10e-3)))
    for f in range(n_frames):
        img = np.zeros((rows, cols), dtype=bool)
        for g in fingers:
            tip = 0.01 + g["speed"] * (f + 1)
            centre = g["y0"] + g["amp"] * np.sin(g["k"] * x)
            half = g["half"] * (1 + 0.25 * np.cos(1.7 * g["k"] * x))
            img |= (np.abs(y[:, None] - centre[None, :]) < half[None, :]) & (x[None, :] < tip)
        images[f] = img
    return images


def _total_run(spacing: float, tolerance: float, images: np.ndarray, edges: bool = True):
    """One run over the frames; returns the pressure at each frame's end, CPU and wall time."""
    cell = HeleShawCell(length=TOTAL_LENGTH, width=TOTAL_WIDTH, spacing=spacing,
                        pixel_size=TOTAL_PIXEL)
    masks = np.stack([cell.mask_from_image(m) for m in images])
    theta = None
    if edges:
        from pde_granular.operators import channel_edge_fractions

        theta = np.stack([channel_edge_fractions(cell, g, m) for g, m in zip(masks, images)])
    eq = PorePressurePDE(cell, P_IN, D)
    rec = _Recorder()
    masker = ChannelMaskTracker(masks, FRAME, pde=eq, edge_fractions=theta)
    c0, t0 = time.process_time(), time.perf_counter()
    eq.solve(eq.initial_state(), t_range=len(masks) * FRAME, solver="exponential",
             tolerance=tolerance, tracker=[rec, masker], backend="numba")
    cpu, wall = time.process_time() - c0, time.perf_counter() - t0
    return cell, masks, np.array(rec.frames), cpu, wall


def _at_centres(fine: np.ndarray, fine_spacing: float, cell) -> np.ndarray:
    """Bilinear values of fine fields ``[frame, x, y]`` at the cell centres of ``cell``."""
    from scipy.interpolate import RegularGridInterpolator

    xf = (np.arange(fine.shape[1]) + 0.5) * fine_spacing
    yf = (np.arange(fine.shape[2]) + 0.5) * fine_spacing
    points = np.stack(np.meshgrid(cell.x, cell.y, indexing="ij"), axis=-1)
    return np.stack([RegularGridInterpolator((xf, yf), f, bounds_error=False,
                                             fill_value=None)(points) for f in fine])


def pareto(rows, noise: float = 0.02):
    """Rows not dominated in (CPU time, max error).

    A row is dominated when another is no slower and its error is lower by more than
    ``noise`` (relative): errors that differ by less are the same total error (the
    time part is far below the spatial one), and a faster run at that error wins.
    """
    front = []
    for r in rows:
        dominated = any(o is not r and o["cpu_per_frame"] <= r["cpu_per_frame"]
                        and o["max"] <= r["max"] * (1 + noise)
                        and (o["cpu_per_frame"] < r["cpu_per_frame"] or o["max"] < r["max"])
                        for o in rows)
        if not dominated:
            front.append(r)
    return sorted(front, key=lambda r: r["cpu_per_frame"])


def replot_total(output: Path) -> None:
    """Front, table and plot again from ``work_precision_total.json``."""
    path = output / "work_precision_total.json"
    result = json.loads(path.read_text())
    front = pareto(result["rows"])
    result["pareto"] = [(r["spacing"], r["tolerance"]) for r in front]
    path.write_text(json.dumps(result, indent=1))
    _plot_total(result["rows"], front, output / "work_precision_total.png")
    print(markdown_total(result["rows"], front))


def total_error_study(output: Path, spacings=TOTAL_SPACINGS, tolerances=TOTAL_TOLERANCES):
    """Total pressure error of a run against its run time, over spacing × tolerance.

    Scene: :func:`finger_images` (10 frames, three fingers growing from the inlet,
    drawn at 0.5 mm/px) on the first 0.2 m × 0.16 m of the paper's cell, D = 0.32 m²/s.
    Each run is the production path: grid masks from the images, the channel edges
    measured on them (eq:channeledge), the channel-mask tracker and the exponential
    solver at the tolerance. Reference: the same on a 0.25 mm grid (each pixel 2 × 2
    cells, the channel's edges on its faces) at tolerance 1e-9; its own error is
    estimated against the 0.5 mm grid. Errors are over the packing (the run's free
    cells) of all frames, relative to p_in: maximum and RMS.
    """
    images = finger_images()
    t0 = time.perf_counter()
    ref_spacing = TOTAL_PIXEL / 2
    _, _, reference, ref_cpu, _ = _total_run(ref_spacing, 1e-9, images, edges=False)
    check_cell, check_masks, check, _, _ = _total_run(TOTAL_PIXEL, 1e-9, images, edges=False)
    ref_at_check = _at_centres(reference, ref_spacing, check_cell)
    diff = np.abs(check - ref_at_check)[~check_masks] / P_IN
    checks = {"reference_spacing": ref_spacing, "reference_cpu_seconds": ref_cpu,
              "pixel_grid_vs_reference_max": float(diff.max()),
              "pixel_grid_vs_reference_rms": float(np.sqrt(np.mean(diff**2)))}
    print(f"reference {reference.shape[1:]} in {time.perf_counter() - t0:.0f} s; the pixel grid "
          f"differs from it by max {checks['pixel_grid_vs_reference_max']:.2e}, rms "
          f"{checks['pixel_grid_vs_reference_rms']:.2e} p_in", flush=True)
    rows = []
    for spacing in spacings:
        truth = None
        for tol in tolerances:
            _total_run(spacing, tol, images[:1])  # compile and warm the caches
            cell, masks, frames, cpu, wall = _total_run(spacing, tol, images)
            if truth is None:
                truth = _at_centres(reference, ref_spacing, cell)
            err = np.abs(frames - truth)[~masks] / P_IN
            row = dict(spacing=spacing, tolerance=tol, max=float(err.max()),
                       rms=float(np.sqrt(np.mean(err**2))), cpu_per_frame=cpu / len(images),
                       wall_per_frame=wall / len(images), cells=int(np.prod(cell.shape)))
            rows.append(row)
            print(f"  dx = {spacing * 1e3:5.3g} mm tol = {tol:7.0e}: max {row['max']:.3e} "
                  f"rms {row['rms']:.3e}  CPU/frame {1e3 * row['cpu_per_frame']:8.2f} ms", flush=True)
    front = pareto(rows)
    result = dict(description="total error (space + time) against run time, "
                  "benchmarks/work_precision.py", checks=checks, rows=rows,
                  pareto=[(r["spacing"], r["tolerance"]) for r in front],
                  machine=dict(platform=platform.platform(), cpus=os.cpu_count(),
                               load_average=os.getloadavg()),
                  total_seconds=time.perf_counter() - t0)
    output.mkdir(parents=True, exist_ok=True)
    (output / "work_precision_total.json").write_text(json.dumps(result, indent=1))
    _plot_total(rows, front, output / "work_precision_total.png")
    print()
    print(markdown_total(rows, front))
    return result


def markdown_total(rows, front) -> str:
    on_front = {(r["spacing"], r["tolerance"]) for r in front}
    lines = ["| grid [mm] | tolerance | max error / p_in | RMS / p_in | CPU per frame [ms] "
             "| Pareto |", "|---:|---:|---:|---:|---:|:---:|"]
    for r in rows:
        lines.append(f"| {r['spacing'] * 1e3:g} | {r['tolerance']:.0e} | {r['max']:.2e} | "
                     f"{r['rms']:.2e} | {1e3 * r['cpu_per_frame']:.3g} | "
                     f"{'yes' if (r['spacing'], r['tolerance']) in on_front else ''} |")
    return "\n".join(lines)


def _plot_total(rows, front, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 5))
    for spacing in sorted({r["spacing"] for r in rows}, reverse=True):
        rs = [r for r in rows if r["spacing"] == spacing]
        ax.loglog([1e3 * r["cpu_per_frame"] for r in rs], [r["max"] for r in rs], "o-",
                  label=f"{spacing * 1e3:g} mm")
        for r in rs:
            ax.annotate(f"{r['tolerance']:.0e}", (1e3 * r["cpu_per_frame"], r["max"]),
                        fontsize=6, xytext=(3, 3), textcoords="offset points")
    ax.loglog([1e3 * r["cpu_per_frame"] for r in front], [r["max"] for r in front], "k--",
              lw=1.5, label="Pareto front")
    ax.set_xlabel("CPU time per 1 ms frame [ms]")
    ax.set_ylabel("max total error over the packing / p_in")
    ax.set_title("total error (space + time) against a 0.25 mm reference\n"
                 "growing fingers, 10 frames, D = 0.32 m²/s; labels: solver tolerance",
                 fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, title="grid spacing")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--integrators", action="store_true",
                        help="compare time integrators on one grid (time error only)")
    parser.add_argument("--quick", action="store_true", help="fewer frames and repeats")
    parser.add_argument("--replot", action="store_true",
                        help="front, table and plot from the stored total-error JSON")
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    if args.replot:
        replot_total(args.output)
        return
    if not args.integrators:
        total_error_study(args.output)
        return
    main_integrators(args)


def main_integrators(args):
    quick = args.quick
    args.frames = 10 if quick else 50
    args.tolerances = [1e-2, 1e-3, 1e-4, 1e-6, 1e-8, 1e-10]
    args.output.mkdir(parents=True, exist_ok=True)

    cell = HeleShawCell()
    nx, ny = cell.shape
    t_start = time.perf_counter()
    load_start = os.getloadavg()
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
    ref_b = exact_frames(cell, P_IN, D, masks_b, FRAME)
    checks["expm_reference_seconds"] = time.perf_counter() - t0
    tight = run_pypde(cell, masks_b, "exponential", None, tolerance=1e-12)[0]
    checks["expm_vs_exponential_1e-12"] = float(np.abs(tight - ref_b).max() / P_IN)
    checks["channel_fraction_last_frame"] = float(masks_b[-1].mean())
    print(f"  expm_multiply vs exponential(tol=1e-12): {checks['expm_vs_exponential_1e-12']:.2e} p_in",
          flush=True)
    rows += scene_rows("fingers", cell, masks_b, ref_b, args)

    print("one simulated second (1000 frames), exponential solver, one thread", flush=True)
    masks_s = growing_fingers(cell.shape, 100 if quick else 1000, seed=2)
    second = {}
    t0 = time.perf_counter()
    tight_s = run_pypde(cell, masks_s, "exponential", None, tolerance=1e-10)[0]
    print(f"  reference run at tol=1e-10: {time.perf_counter() - t0:.1f} s", flush=True)
    for tol in (1e-4, 1e-6):
        t0 = time.perf_counter()
        frames, t_solve, t_compile, t_cpu, info = run_pypde(cell, masks_s, "exponential", None,
                                                            tolerance=tol)
        second[f"tol={tol:g}"] = dict(
            frames=len(masks_s), solver_seconds=t_solve, cpu_seconds=t_cpu,
            wall_seconds=time.perf_counter() - t0,
            compile_seconds=t_compile, rate_evaluations=info["rate_evaluations"],
            bounded=bool(frames.min() >= 0 and frames.max() <= P_IN),
            error_vs_tight=float(np.abs(frames - tight_s).max() / P_IN),
            estimated_error_sum=float(info["estimated_error_sum"]),
        )
        print(f"  tol={tol:g}: {len(masks_s)} frames in {t_solve:.2f} s solver wall time, "
              f"{t_cpu:.2f} s CPU incl. trackers, "
              f"{second[f'tol={tol:g}']['wall_seconds']:.2f} s wall incl. compile and trackers; "
              f"max error against tol=1e-10: {second[f'tol={tol:g}']['error_vs_tight']:.2e} p_in",
              flush=True)

    summary = summarise(rows)
    result = dict(
        description="work-precision of pore-pressure integrators, see benchmarks/work_precision.py",
        machine=dict(platform=platform.platform(), python=sys.version.split()[0],
                     cpus=os.cpu_count(), load_average_start=load_start,
                     load_average_end=os.getloadavg()),
        grid=list(cell.shape), spacing=cell.spacings, diffusivity=D, p_in=P_IN, frame_interval=FRAME,
        quick=quick, checks=checks, rows=rows, one_second=second, summary=summary,
        total_seconds=time.perf_counter() - t_start,
    )
    (args.output / "work_precision.json").write_text(json.dumps(result, indent=1, default=float))
    plot(rows, args.output / "work_precision.png")
    print()
    print(markdown(rows))
    print()
    for scene, entries in summary.items():
        for label, entry in entries.items():
            print(f"{scene} [{label}]: " + ", ".join(
                f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in entry.items()))
    print(f"total {result['total_seconds']:.0f} s")


if __name__ == "__main__":
    main()
