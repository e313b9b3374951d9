"""Pressure error next to the channel: where the channel edge carries ``p_in``.

A static rectangular finger from the inlet (edges not aligned with any coarse grid)
is held at ``p_in``; the packing starts at zero. The pressure after ``t`` on coarse
grids is compared with a converged reference on a grid whose faces follow the
finger's edges exactly (so its channel is the finger itself), for three places of the
Dirichlet value (eq:channeledge in :mod:`pde_granular.operators`):

* ``centre``: ``p_in`` at the channel cells' centres (θ = 1, the former rule);
* ``face``: on the channel cells' faces (θ = 1/2, the default);
* ``sub-cell``: at the edge's distance measured on an image of the finger at the
  reference resolution (:func:`~pde_granular.operators.channel_edge_fractions`).

Errors are relative to ``p_in``: the maximum and the RMS over the packing (the free
cells of the coarse grid), and the maximum over the cells farther than 1.5 cells
from the finger's two re-entrant corners (the tip corners), where any scheme
converges slowly. Both time integrations are exact to 1e-10 (exponential solver);
the reference's own error is estimated from the reference grid and one twice as
coarse.

Run: ``python benchmarks/channel_edge_convergence.py`` (about a minute on one core);
writes ``benchmarks/results/channel_edge_convergence.json``.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from pde_granular import HeleShawCell, PorePressurePDE
from pde_granular.operators import channel_edge_fractions

LENGTH, WIDTH = 0.1, 0.05  # m
TIP, Y_LO, Y_HI = 43.5e-3, 18.5e-3, 31.5e-3  # m: finger x < TIP, Y_LO < y < Y_HI
D, P_IN = 0.32, 1.0
REF_SPACING = 0.25e-3  # m; the finger's edges lie on its faces
SCHEMES = ("centre", "face", "sub-cell")


def finger_image(spacing: float) -> np.ndarray:
    """The finger drawn at ``spacing`` per pixel, ``[row, col] = [y, x]``."""
    rows, cols = int(round(WIDTH / spacing)), int(round(LENGTH / spacing))
    x = (np.arange(cols) + 0.5) * spacing
    y = (np.arange(rows) + 0.5) * spacing
    return (x[None, :] < TIP) & (y[:, None] > Y_LO) & (y[:, None] < Y_HI)


def solve(spacing: float, scheme: str, t: float, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pressure [p_in] after ``t`` on a grid of ``spacing``, and its channel mask."""
    cell = HeleShawCell(length=LENGTH, width=WIDTH, spacing=spacing, pixel_size=REF_SPACING)
    mask = cell.mask_from_image(image)
    theta = {"centre": 1.0, "face": None,
             "sub-cell": channel_edge_fractions(cell, mask, image)}[scheme]
    eq = PorePressurePDE(cell, P_IN, D, channel_mask=mask, edge_fractions=theta)
    state = eq.initial_state()
    out = eq.solve(state, t_range=t, solver="exponential", tolerance=1e-10, tracker=None)
    return out.data.copy(), mask


def restrict(fine: np.ndarray, fine_spacing: float, spacing: float) -> np.ndarray:
    """Bilinear value of a fine field at the centres of a grid of ``spacing``."""
    from scipy.interpolate import RegularGridInterpolator

    xf = (np.arange(fine.shape[0]) + 0.5) * fine_spacing
    yf = (np.arange(fine.shape[1]) + 0.5) * fine_spacing
    nx, ny = int(round(LENGTH / spacing)), int(round(WIDTH / spacing))
    x = (np.arange(nx) + 0.5) * spacing
    y = (np.arange(ny) + 0.5) * spacing
    points = np.stack(np.meshgrid(x, y, indexing="ij"), axis=-1)
    return RegularGridInterpolator((xf, yf), fine, bounds_error=False, fill_value=None)(points)


def errors(coarse: np.ndarray, mask: np.ndarray, reference: np.ndarray, spacing: float,
           ref_spacing: float = REF_SPACING) -> dict:
    err = np.abs(coarse - restrict(reference, ref_spacing, spacing))
    free = ~mask
    nx, ny = coarse.shape
    x = (np.arange(nx) + 0.5) * spacing
    y = (np.arange(ny) + 0.5) * spacing
    far = np.ones(coarse.shape, bool)
    for yc in (Y_LO, Y_HI):
        far &= np.hypot(x[:, None] - TIP, y[None, :] - yc) > 1.5 * spacing
    return {
        "max": float(err[free].max()),
        "rms": float(np.sqrt(np.mean(err[free] ** 2))),
        "max_beyond_corners": float(err[free & far].max()),
    }


def main(times=(1e-3, 10e-3), spacings=(5e-3, 2.5e-3, 2e-3, 1.25e-3, 0.625e-3)) -> dict:
    image = finger_image(REF_SPACING)
    result: dict = {"reference_spacing": REF_SPACING, "cases": []}
    for t in times:
        t0 = time.perf_counter()
        reference, _ = solve(REF_SPACING, "face", t, image)
        half, half_mask = solve(2 * REF_SPACING, "face", t, image)
        ref_err = errors(half, half_mask, reference, 2 * REF_SPACING)
        print(f"t = {t * 1e3:g} ms: reference {reference.shape} in {time.perf_counter() - t0:.1f} s; "
              f"the grid twice as coarse differs by max {ref_err['max']:.2e}, "
              f"rms {ref_err['rms']:.2e}")
        result.setdefault("reference_check", {})[f"{t:g}"] = ref_err
        for spacing in spacings:
            for scheme in SCHEMES:
                coarse, mask = solve(spacing, scheme, t, image)
                e = errors(coarse, mask, reference, spacing)
                result["cases"].append({"t": t, "spacing": spacing, "scheme": scheme, **e})
                print(f"  dx = {spacing * 1e3:5.3g} mm {scheme:8s}: max {e['max']:.3e}  "
                      f"rms {e['rms']:.3e}  max beyond corners {e['max_beyond_corners']:.3e}")
    # observed orders between successive halvings (5 → 2.5 → 1.25 → 0.625 mm)
    for t in times:
        for scheme in SCHEMES:
            rows = sorted((c for c in result["cases"] if c["t"] == t and c["scheme"] == scheme
                           and c["spacing"] in (5e-3, 2.5e-3, 1.25e-3, 0.625e-3)),
                          key=lambda c: -c["spacing"])
            for key in ("max", "rms", "max_beyond_corners"):
                orders = [math.log2(a[key] / b[key]) for a, b in zip(rows, rows[1:])]
                result.setdefault("orders", []).append(
                    {"t": t, "scheme": scheme, "measure": key, "orders": orders})
                print(f"  order t={t * 1e3:g} ms {scheme:8s} {key:18s}: "
                      + ", ".join(f"{o:.2f}" for o in orders))
    return result


if __name__ == "__main__":
    out = main()
    path = Path(__file__).with_name("results") / "channel_edge_convergence.json"
    path.parent.mkdir(exist_ok=True)
    path.write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {path}", file=sys.stderr)
