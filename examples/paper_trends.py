"""The forward model against the paper's trends: runs at several pressures and seeds.

Runs the virtual experiment (the default forward model, no camera analysis) at each
injection pressure and seed, measures on its truth what the paper measured on its
films, and writes ``paper_trends.json`` and a Markdown table ``paper_trends.md``
(paper vs model, mean ± sd over seeds) into the output folder.

    python examples/paper_trends.py --pressures 50 250 --seeds 0 1 2 --frames 400

What is measured (all on the truth, the forward grid, SI inside):

- delay: first frame whose compacted zone (appendix A2: total displacement above
  70 µm, closing with a 1 cm disk, largest cluster) is not empty [ms];
- front speed: slope of the zone's most advanced x against time while it is within
  the first 25 cm, and after that [m/s];
- t_c: first time the front is within one cell of the outlet [ms];
- peak |v| and peak ∇·v: the largest 99.9th percentile over frames before t_c, of
  the bead velocity and of the divergence of the velocity averaged over 14 mm (the
  paper's DIC subset, 20 px at 0.7 mm/px), read where that average holds no channel
  cell, as a DIC subset must lie in the packing to be correlated [m/s, 1/s];
- ∇P_c near the tip: ``−c/α`` of the paper's fit ``|v| = α|∇P| + c`` (eq:alphafit)
  over the moving cells ahead of the most advanced tip in the central half width,
  early (first quarter of t_c) and at t_c [kPa/cm];
- |∇P| at the most advanced tips: mean over frames before t_c of the largest
  gradient on the interface cells within 1 cm of the most advanced tip [kPa/cm];
- fractal dimension: box counting of the channel image at t_c (or the last frame);
- C_dir: mean cos between −∇P and the total displacement where it exceeds 70 µm
  (eq:dotprod), at t_c.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from scipy import ndimage

from pde_granular.virtual.diagnostics import (
    divergence_at_dic_scale,
    fit_growth_law,
    measured_growth_law,
)
from pde_granular.virtual.experiment import run_virtual_experiment
from pde_granular.virtual.growth import grid_gradient, interface_cells
from trackers.compaction import compacted_zone, front_depth
from trackers.patterns import box_counting_dimension

#: the paper's numbers (Figs. H, frontC, frontD, appendix A1, t_c of the text)
PAPER = {
    "delay_ms": "≈ 10",
    "front_speed_early_m_s": "8–10",
    "front_speed_late_m_s": "1.5–3",
    "t_c_ms": {50: 380, 100: 240, 150: 230, 200: 250, 250: 170},
    "peak_speed_m_s": "≈ 1",
    "peak_divergence_1_s": "≈ 2.5",
    "typical_divergence_1_s": "≈ 2.5",
    "typical_speed_m_s": "≈ 1",
    "threshold_early_kPa_cm": "10–15",
    "threshold_tc_kPa_cm": "1–2",
    "tip_gradient_kPa_cm": "40–60 (250 kPa)",
    "fractal_dimension": "1.5–1.6",
    "c_dir": "near 1",
}
DISPLACEMENT = 70e-6  # m
KPA_CM = 1e5  # Pa/m


def _slope(t, x):
    if len(t) < 3:
        return float("nan")
    return float(np.polyfit(t, x, 1)[0])


def measure(exp) -> dict:
    """Every row of the table for one run."""
    cell = exp.cell
    dx = cell.spacings[0]
    dt = float(exp.parameters["frame_interval"])
    p_in = float(exp.parameters["p_in"])
    times = exp.times
    n = exp.n_frames
    fronts = np.full(n, np.nan)
    for k in range(n):
        mag = np.nan_to_num(np.hypot(*exp.displacement[k]))
        zone = compacted_zone(mag.T, DISPLACEMENT, 0.01 / dx)
        if zone.any():
            fronts[k] = front_depth(zone, cell.x)
    seen = np.flatnonzero(np.isfinite(fronts))
    out: dict = {}
    out["delay_ms"] = float(times[seen[0]] * 1e3) if seen.size else float("nan")
    reached = np.flatnonzero(fronts >= cell.x[-1] - 0.5 * dx)
    k_c = int(reached[0]) if reached.size else None
    out["t_c_ms"] = float(times[k_c] * 1e3) if k_c is not None else float("nan")
    last = k_c if k_c is not None else n - 1
    ok = np.isfinite(fronts[: last + 1])
    t_ok, f_ok = times[: last + 1][ok], fronts[: last + 1][ok]
    early = f_ok <= 0.25
    out["front_speed_early_m_s"] = _slope(t_ok[early], f_ok[early])
    out["front_speed_late_m_s"] = _slope(t_ok[~early], f_ok[~early])
    # velocities before t_c
    win = max(1, int(round(0.014 / dx)))
    peaks_v, peaks_div, peaks_zero = [], [], []
    for k in range(1, last + 1):
        v = np.nan_to_num(exp.velocity[k])
        packing = ~exp.channel_masks[k]
        speed = np.hypot(v[0], v[1])[packing]
        peaks_v.append(np.percentile(speed, 99.9))
        peaks_div.append(np.percentile(np.abs(divergence_at_dic_scale(v, ~packing, dx)), 99.9))
        # the earlier reading: the channel's zeros averaged in (a band of spurious
        # |∇·v| ≈ |v| / 14 mm along every wall of the channel)
        vs = [ndimage.uniform_filter(c, win, mode="nearest") for c in v]
        div = np.gradient(vs[0], dx, axis=0) + np.gradient(vs[1], dx, axis=1)
        peaks_zero.append(np.percentile(np.abs(div[packing]), 99.9))
    out["peak_speed_m_s"] = float(np.max(peaks_v)) if peaks_v else float("nan")
    out["peak_divergence_1_s"] = float(np.max(peaks_div)) if peaks_div else float("nan")
    out["peak_divergence_zero_filled_1_s"] = float(np.max(peaks_zero)) if peaks_zero else float("nan")
    # the typical peak: median over the frames of each frame's peak
    out["typical_divergence_1_s"] = float(np.median(peaks_div)) if peaks_div else float("nan")
    out["typical_speed_m_s"] = float(np.median(peaks_v)) if peaks_v else float("nan")
    raw = np.abs(np.nan_to_num(exp.divergence[1: last + 1]))
    out["divergence_cell_p50_p99_max_1_s"] = [float(np.percentile(raw[raw > 0], q))
                                              if (raw > 0).any() else 0.0 for q in (50, 99, 100)]
    # the paper's rheology fit ahead of the tip, central half width
    ny = cell.shape[1]
    central = slice(ny // 4, 3 * ny // 4)

    def threshold_fit(ks):
        g_all, v_all = [], []
        for k in ks:
            m = exp.channel_masks[k]
            if not m.any():
                continue
            tip = np.flatnonzero(m.any(axis=1)).max()
            gx, gy = grid_gradient(exp.pressure[k], dx, p_in, 0.0, m)
            g = np.hypot(gx, gy)[tip + 1:, central]
            v = np.hypot(*np.nan_to_num(exp.velocity[k]))[tip + 1:, central]
            moving = v > 1e-3
            g_all.append(g[moving])
            v_all.append(v[moving])
        if not g_all:
            return float("nan")
        g, v = np.concatenate(g_all), np.concatenate(v_all)
        if g.size < 10:
            return float("nan")
        a, c = np.polyfit(g, v, 1)
        return float(-c / a / KPA_CM) if a > 0 else float("nan")

    q = max(2, last // 4)
    out["threshold_early_kPa_cm"] = threshold_fit(range(1, q))
    out["threshold_tc_kPa_cm"] = threshold_fit(range(max(1, last - 10), last + 1))
    tips = []
    for k in range(1, last + 1):
        m = exp.channel_masks[k]
        if not m.any():
            continue
        itf = interface_cells(m)
        tip = np.flatnonzero(m.any(axis=1)).max()
        near = itf.copy()
        near[: max(0, tip - int(round(0.01 / dx)))] = False
        gx, gy = grid_gradient(exp.pressure[k], dx, p_in, 0.0, m)
        g = np.hypot(gx, gy)[near]
        if g.size:
            tips.append(g.max())
    out["tip_gradient_kPa_cm"] = float(np.mean(tips) / KPA_CM) if tips else float("nan")
    img = exp.channel_masks_image[last]
    try:
        px = float(exp.geometry.pixel_size_x)
        out["fractal_dimension"] = float(box_counting_dimension(
            img, min_size=max(2.0, 2 * dx / px)).dimension) if img.sum() > 50 else float("nan")
    except ValueError:
        out["fractal_dimension"] = float("nan")
    gx, gy = grid_gradient(exp.pressure[last], dx, p_in, 0.0, exp.channel_masks[last])
    ux, uy = (np.nan_to_num(c) for c in exp.displacement[last])
    mag = np.hypot(ux, uy)
    sel = (mag > DISPLACEMENT) & (np.hypot(gx, gy) > 0)
    out["c_dir"] = float(np.mean(-(gx * ux + gy * uy)[sel] / (np.hypot(gx, gy)[sel] * mag[sel]))) \
        if sel.any() else float("nan")
    out["max_solid_fraction"] = float(np.nanmax(exp.solid_fraction))
    area = cell.cell_area
    out["bead_area_change_rel"] = float(exp.solid_fraction[-1].sum() / exp.solid_fraction[0].sum() - 1)
    law = fit_growth_law(measured_growth_law(exp.channel_masks, exp.pressure, dx, p_in, dt,
                                             threshold=exp.threshold, mobility=exp.mobility,
                                             solid_fraction=exp.solid_fraction,
                                             open_fraction=exp.parameters["open_fraction"]),
                         exp.threshold)
    out["growth_law"] = law
    out["mobility_put_in"] = float(exp.parameters["mobility"])
    out["frames"] = n
    out["channel_area_m2"] = float(exp.channel_masks[last].sum() * area)
    return out


def _fmt(values):
    v = np.array([x for x in values if np.isfinite(x)], dtype=float)
    missing = len(values) - v.size
    if v.size == 0:
        return "not reached" if missing else "—"
    text = f"{v.mean():.3g} ± {v.std(ddof=1):.2g}" if v.size > 1 else f"{v.mean():.3g}"
    return text + (f" ({missing} of {len(values)} not reached)" if missing else "")


ROWS = [
    ("delay before the first displacement (ms)", "delay_ms"),
    ("front speed, first 25 cm (m/s)", "front_speed_early_m_s"),
    ("front speed, after (m/s)", "front_speed_late_m_s"),
    ("t_c (ms)", "t_c_ms"),
    ("peak \\|v\\| (m/s)", "peak_speed_m_s"),
    ("typical peak \\|v\\| (median over frames, m/s)", "typical_speed_m_s"),
    ("peak ∇·v at the 14 mm DIC scale (1/s)", "peak_divergence_1_s"),
    ("typical peak ∇·v (median over frames, 1/s)", "typical_divergence_1_s"),
    ("∇P_c ahead of the tip, early (kPa/cm)", "threshold_early_kPa_cm"),
    ("∇P_c ahead of the tip, at t_c (kPa/cm)", "threshold_tc_kPa_cm"),
    ("\\|∇P\\| at the most advanced tips (kPa/cm)", "tip_gradient_kPa_cm"),
    ("fractal dimension of the channel at t_c", "fractal_dimension"),
    ("C_dir at t_c", "c_dir"),
    ("largest solid fraction (limit 0.64)", "max_solid_fraction"),
]


def table(results: dict) -> str:
    pressures = sorted({int(k.split("_")[0]) for k in results})
    head = "| quantity | paper | " + " | ".join(f"{p} kPa" for p in pressures) + " |"
    lines = [head, "|" + "---|" * (2 + len(pressures))]
    for label, key in ROWS:
        paper = PAPER.get(key, "")
        if isinstance(paper, dict):
            paper = ", ".join(f"{paper[p]}" for p in pressures if p in paper) + " (per column)"
        cells = []
        for p in pressures:
            vals = [r[key] for name, r in results.items() if int(name.split("_")[0]) == p]
            cells.append(_fmt(vals))
        lines.append(f"| {label} | {paper} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pressures", type=float, nargs="+", default=[50, 100, 150, 200, 250],
                    help="injection overpressures [kPa]")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--frames", type=int, default=400, help="frames per run (1 ms each)")
    ap.add_argument("--output", type=Path, default=Path("paper_trends_runs"))
    ap.add_argument("--merge", type=Path, nargs="*", default=[],
                    help="further output folders whose paper_trends.json joins the table")
    args = ap.parse_args(argv)
    args.output.mkdir(parents=True, exist_ok=True)
    json_path = args.output / "paper_trends.json"
    results = json.loads(json_path.read_text()) if json_path.exists() else {}
    for p in args.pressures:
        for seed in args.seeds:
            name = f"{int(p)}_{seed}"
            if name in results:
                continue
            t0 = time.perf_counter()
            exp = run_virtual_experiment(args.output / name, p_in=p * 1e3, n_frames=args.frames,
                                         pixel_size=1e-3, seed=seed, write_frames=False,
                                         progress=False)
            r = measure(exp)
            r["seconds"] = time.perf_counter() - t0
            results[name] = r
            json_path.write_text(json.dumps(results, indent=1))
            print(name, {k: r[k] for k in ("t_c_ms", "fractal_dimension", "peak_divergence_1_s",
                                           "max_solid_fraction", "seconds")}, flush=True)
    for other in args.merge:
        results.update(json.loads((other / "paper_trends.json").read_text()))
    (args.output / "paper_trends.md").write_text(table(results) + "\n")
    print(table(results))


if __name__ == "__main__":
    main()
