"""Appendix A1 measured: how much do advection, compaction and the ideal-gas form matter?

The paper drops the terms ``−v·∇P − (P/φ)∇·v`` of eq:airevolution (appendix A1
estimates them as small) and replaces the absolute pressure of eq:presseq by P0. This
script runs the same virtual experiment at 50, 150 and 250 kPa and analyses its frames
with

* ``base``: diffusion only (the paper's model);
* ``dic``: plus advection and compaction with the velocity measured by DIC;
* ``truth``: plus advection and compaction with the forward model's true velocity;
* ``nonlinear``: the ideal-gas form eq:presseq (diffusion only);

and reports, against ``base``, the largest change of the pressure field (relative to
``p_in``), the change of the mean width-averaged profile, and the change of the fitted
Bingham slope α and threshold ∇P_c (fits with the DIC velocity of the same film).

    python examples/appendix_a1.py [--frames 120] [--seeds 0 1 2] [--output a1_results]

Each seed is another virtual experiment (thresholds, growth, speckle: ``virtual.seed``)
analysed the four ways. Writes ``appendix_a1.json`` (one row per pressure, variant and
seed) and prints the README's Markdown table of the mean ± sample standard deviation
over the seeds (``--table JSON`` prints it again from a stored file). About 5 minutes
per seed on 2 cores.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import xarray as xr

from pde_granular.app.pipeline import run_scene
from pde_granular.io.derived import open_stored
from pde_granular.app.scenes import load_scene
from trackers.coupling import rheology_from_datasets

PRESSURES = (50e3, 150e3, 250e3)


def _scene(p_in: float, n_frames: int, variant: str, seed: int = 0):
    overrides = {
        "injection__p_in": p_in,
        "virtual__seed": seed,
        "time__n_frames": n_frames,
        # the forward model's defaults (linear A3 growth on thresholds flat in
        # 0.2-5 kPa/cm, jamming at 0.64), one threshold field for all pressures
        # the camera the README table was measured with (the default scene's camera is
        # finer, for the compaction front, at about three times the cost per run)
        "cell__pixel_size": 2.5e-3,
        "analyses__subset_step": 3,
        "analyses__figures": False,
        "analyses__strain": False,
        "analyses__compaction": False,
        "analyses__rheology": False,
        "analyses__laplace": False,
    }
    if variant == "dic":
        overrides.update(material__velocity="dic", analyses__dic=True)
    else:
        overrides.update(analyses__dic=False)
    if variant == "truth":
        overrides["material__velocity"] = "truth"
    if variant == "nonlinear":
        overrides["material__nonlinear"] = True
    return load_scene(None, **overrides)


def _fit(results: Path, dic: Path) -> tuple[float, float]:
    # dic.nc stores the increments; open_stored derives the velocities the fit reads
    with xr.open_dataset(results) as p, open_stored(dic) as d:
        rheo = rheology_from_datasets(p, d)
    return float(np.nanmedian(rheo["alpha"])), float(np.nanmedian(rheo["threshold_gradient"]))


VARIANTS = {"dic": "advection + compaction, DIC velocity",
            "truth": "advection + compaction, true velocity",
            "nonlinear": "ideal-gas form"}


def _spread(values, fmt: str) -> str:
    """``mean ± sd`` of a list in ``fmt`` (sample standard deviation; no ± for one value)."""
    v = np.asarray(values, dtype=float)
    if v.size < 2:
        return fmt.format(v.mean())
    return fmt.format(v.mean()) + " ± " + fmt.replace("+", "").format(v.std(ddof=1))


def table(rows: list[dict]) -> str:
    """The README's table of ``rows`` (mean ± sd over their seeds) and the baselines.

    The threshold's change is given in kPa/cm, not relative: the baseline's fitted ∇P_c
    lies near zero, where a ratio to it means nothing.
    """
    lines = ["| p_in (kPa) | variant | max ΔP / p_in | max ΔP_x / p_in | Δα / α (%) | Δ∇P_c (kPa/cm) |",
             "|---|---|---|---|---|---|"]
    pressures = sorted({r["p_in_kPa"] for r in rows})
    for p_in in pressures:
        for variant, name in VARIANTS.items():
            group = [r for r in rows if r["p_in_kPa"] == p_in and r["variant"] == variant]
            if not group:
                continue
            cells = [_spread([r["max_pressure_change"] for r in group], "{:.3f}"),
                     _spread([r["max_profile_change"] for r in group], "{:.3f}"),
                     _spread([100 * r["alpha_change"] for r in group], "{:+.1f}"),
                     # ∇P_c [Pa/m] → kPa/cm: / 1e5
                     _spread([r["threshold_change"] * r["threshold_base"] / 1e5 for r in group],
                             "{:+.3f}")]
            lines.append(f"| {p_in:.0f} | {name} | " + " | ".join(cells) + " |")
    for p_in in pressures:
        group = [r for r in rows if r["p_in_kPa"] == p_in and r["variant"] == "dic"]
        lines.append(f"baseline at {p_in:.0f} kPa, seeds {[r['seed'] for r in group]}: α "
                     f"{_spread([r['alpha_base'] for r in group], '{:.3g}')} m²/(Pa s), ∇P_c "
                     f"{_spread([r['threshold_base'] / 1e5 for r in group], '{:.3f}')} kPa/cm")
    return "\n".join(lines)


def main(argv=None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--output", default="a1_results")
    parser.add_argument("--table", type=Path, metavar="JSON",
                        help="print the table of a stored appendix_a1.json and stop")
    args = parser.parse_args(argv)
    if args.table is not None:
        rows = json.loads(args.table.read_text())
        print(table(rows))
        return rows
    out = Path(args.output)
    rows = []
    for p_in in PRESSURES:
        for seed in args.seeds:
            runs = {}
            for variant in ("dic", "base", "truth", "nonlinear"):
                runs[variant] = run_scene(
                    _scene(p_in, args.frames, variant, seed),
                    out / f"{int(p_in / 1e3)}kPa_seed{seed}_{variant}", progress=False)
            dic_file = runs["dic"].files["dic"]
            with xr.open_dataset(runs["base"].results) as base:
                p_base = base["pressure"].values
                prof_base = p_base.mean(axis=2)
            alpha_base, thr_base = _fit(runs["base"].results, dic_file)
            for variant in ("dic", "truth", "nonlinear"):
                with xr.open_dataset(runs[variant].results) as ds:
                    p = ds["pressure"].values
                alpha, thr = _fit(runs[variant].results, dic_file)
                rows.append({
                    "p_in_kPa": p_in / 1e3,
                    "seed": seed,
                    "variant": variant,
                    "max_pressure_change": float(np.max(np.abs(p - p_base)) / p_in),
                    "max_profile_change": float(np.max(np.abs(p.mean(axis=2) - prof_base))
                                                / p_in),
                    "alpha_change": alpha / alpha_base - 1,
                    "threshold_change": thr / thr_base - 1 if thr_base else float("nan"),
                    "alpha_base": alpha_base,
                    "threshold_base": thr_base,
                })
            (out / "appendix_a1.json").write_text(json.dumps(rows, indent=2))
    print(table(rows))
    return rows


if __name__ == "__main__":
    main()
