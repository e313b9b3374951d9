"""Where the analysis's pressure error against the virtual truth comes from.

Reads a finished run of a virtual scene (``results.nc`` and ``virtual/truth.nc``) and
takes the error of the analysed pressure against the truth apart, one difference
at a time:

1. **time stamps**: the paper's Crank–Nicolson scheme (eq:C-N) replayed on the
   analysis grid with the run's own masks and D must reproduce ``results.nc``
   when record k is the end of frame k − 1 (mask k applied from ``t = k Δt`` on, the
   truth's convention); the replay shifted by one frame shows what an off-by-one
   would cost;
2. **segmentation**: the same replay with the truth's channels (its finer grid's
   masks averaged onto the analysis grid, a cell is channel when at least half of
   its fine cells are) instead of the segmented ones;
3. **diffusivity**: with the truth's mean-porosity D instead of the analysis's;
4. **grid**: the analysis grid against the truth's own integrator on its finer grid
   with the same physics (truth channels, mean porosity, no bead motion), averaged
   onto the analysis grid (the averaging of ``r × r`` fine cells under one coarse
   cell is the cell-centre alignment);
5. **porosity field** and **transport terms**: the physics the analysis leaves out
   (:func:`pde_granular.virtual.diagnostics.pressure_physics_budget`).

Each row is the RMS and the maximum over every cell and record of ``|ΔP| / p_in``.

    python examples/truth_error_budget.py /tmp/forward-run
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import xarray as xr

from pde_granular.geometry import HeleShawCell
from pde_granular.references.crank_nicolson import crank_nicolson_reference
from pde_granular.virtual.diagnostics import pressure_physics_budget
from pde_granular.virtual.experiment import load_virtual_experiment, restrict


def _row(a, b, p_in: float) -> dict:
    e = np.abs(np.asarray(a, float) - np.asarray(b, float)) / p_in
    return {"rms": float(np.sqrt(np.mean(e**2))), "max": float(e.max())}


def _replay(cell, p_in, diffusivity, masks, interval, *, shift: int = 1) -> np.ndarray:
    """eq:C-N replayed; record k is the end of frame k − shift (``shift`` = 1: the run's)."""
    ends = crank_nicolson_reference(cell, p_in, diffusivity, masks, interval,
                                    rannacher_steps=2)
    out = np.zeros_like(ends)
    if shift > 0:
        out[shift:] = ends[:-shift]
    else:
        out[:] = ends
    out[np.broadcast_to(masks, out.shape)] = p_in
    return out


def budget(run: Path) -> dict:
    """Every row of the decomposition for the run in ``run``."""
    with xr.open_dataset(run / "results.nc") as ds:
        analysed = ds["pressure"].values
        masks = ds["channel_mask"].values.astype(bool)
        d_analysis = ds["diffusivity"].values
        times = ds["time"].values
        attrs = dict(ds.attrs)
    p_in = float(attrs["p_in"])
    cell = HeleShawCell(length=float(attrs["length"]), width=float(attrs["width"]),
                        spacing=float(attrs["spacing_x"]), gap=float(attrs["gap"]))
    exp = load_virtual_experiment(run / "virtual")
    interval = float(exp.parameters["frame_interval"])
    index = np.rint(times / interval).astype(int)
    if not np.array_equal(index, np.arange(exp.n_frames)):
        raise ValueError("the budget needs every frame stored (store_every = 1)")
    factor = exp.refinement
    truth = restrict(exp.pressure, factor)
    truth_masks = restrict(exp.channel_masks.astype(float), factor) >= 0.5
    d_truth = np.asarray(exp.diffusivity, float)
    rows = {"analysis against truth": _row(analysed, truth, p_in)}
    own = _replay(cell, p_in, d_analysis, masks, interval)
    rows["1. analysis against eq:C-N replay (own masks, own D)"] = _row(analysed, own, p_in)
    rows["1. the same replay one frame late"] = _row(
        own, _replay(cell, p_in, d_analysis, masks, interval, shift=2), p_in)
    true_masks = _replay(cell, p_in, d_analysis, truth_masks, interval)
    rows["2. segmentation: own masks against truth masks"] = _row(own, true_masks, p_in)
    true_d = _replay(cell, p_in, d_truth, truth_masks, interval)
    rows["3. diffusivity: analysis D against truth mean D"] = _row(true_masks, true_d, p_in)
    physics = pressure_physics_budget(exp, keep_rigid=True)
    rows["4. grid: truth-mask replay (truth D) against the fine rigid replay"] = _row(
        true_d, physics["rigid_pressure"], p_in)
    rows["4.-5. truth-mask replay (truth D) against truth"] = _row(true_d, truth, p_in)
    for key, label in (("rigid", "5. truth against its own rigid replay (mean porosity)"),
                       ("porosity_field", "5. porosity field against mean porosity"),
                       ("transport", "5. transport terms (advection, compaction source)")):
        rows[label] = {"rms": physics[f"{key}_rms"], "max": physics[f"{key}_max"]}
    div = np.abs(np.nan_to_num(exp.divergence))
    speed = np.hypot(*np.nan_to_num(exp.velocity).transpose(1, 0, 2, 3))
    return {"rows": rows, "p_in": p_in, "frames": int(exp.n_frames), "refinement": factor,
            "divergence_p99_max_1_s": [float(np.percentile(div[div > 0], 99)) if (div > 0).any()
                                       else 0.0, float(div.max())],
            "speed_max_m_s": float(speed.max())}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, help="output folder of a virtual scene's run")
    ap.add_argument("--json", type=Path, default=None, help="also write the rows here")
    args = ap.parse_args(argv)
    out = budget(args.run)
    print("| difference | RMS / p_in | max / p_in |")
    print("|---|---|---|")
    for label, r in out["rows"].items():
        print(f"| {label} | {r['rms']:.3g} | {r['max']:.3g} |")
    print(f"truth ∇·v: 99th percentile {out['divergence_p99_max_1_s'][0]:.3g} 1/s, "
          f"max {out['divergence_p99_max_1_s'][1]:.3g} 1/s; max |v| {out['speed_max_m_s']:.3g} m/s")
    if args.json is not None:
        args.json.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
