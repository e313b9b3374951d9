"""Error of each analysis stage against the ground truth of a virtual experiment.

Every number reported here compares what the analysis chain recovered from the
rendered frames alone with what the forward model put in: channel masks
(segmentation), frame-to-frame displacements (DIC), the pressure field (PDE on the
segmented masks), the compaction front, and the Bingham mobility α = h²/μ_B and
threshold ∇P_c. The truth pressure is the forward model's own, on a grid finer than
the analysis grid and integrated by a different method; it is averaged onto the
analysis grid before the comparison, so the error is the analysis's real one
(discretisation, mean-porosity diffusivity, dropped or DIC-fed transport terms).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from ..io.schema import subset_dims

__all__ = ["intersection_over_union", "compare_with_truth", "restrict_to"]


def intersection_over_union(a, b) -> float:
    """IoU of two boolean images; 1 when both are empty."""
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    union = np.logical_or(a, b).sum()
    return 1.0 if union == 0 else float(np.logical_and(a, b).sum() / union)


def _mask_scores(image_masks, truth_masks) -> dict[str, float]:
    scores = [intersection_over_union(m, t) for m, t in zip(image_masks, truth_masks) if t.any()]
    if not scores:
        return {"mask_iou_min": float("nan"), "mask_iou_mean": float("nan")}
    return {"mask_iou_min": float(np.min(scores)), "mask_iou_mean": float(np.mean(scores))}


def restrict_to(fine, coarse_shape) -> np.ndarray:
    """Average the blocks of fine cells under each coarse cell (trailing two axes).

    The truth pressure lives on the forward model's grid, an integer refinement of the
    analysis grid; the mean of the ``r × r`` fine cells is the cell average the coarse
    finite-volume value stands for.
    """
    fine = np.asarray(fine, dtype=float)
    nx, ny = fine.shape[-2:]
    cx, cy = coarse_shape
    rx, ry = nx // cx, ny // cy
    if rx * cx != nx or ry * cy != ny:
        raise ValueError(f"the truth grid {nx} x {ny} is not a refinement of the analysis "
                         f"grid {cx} x {cy}")
    return fine.reshape(fine.shape[:-2] + (cx, rx, cy, ry)).mean(axis=(-3, -1))


def _pressure_error(results: Path, truth: xr.Dataset, p_in: float) -> dict[str, float]:
    # records are matched by time: a run may store every n-th frame only
    interval = float(truth["time"].values[1] - truth["time"].values[0])
    with xr.open_dataset(results) as ds:
        index = np.rint(ds["time"].values / interval).astype(int)
        got = ds["pressure"].values
    expected = restrict_to(truth["pressure"].values[index], got.shape[-2:])
    err = np.abs(got - expected) / p_in
    return {"pressure_error": float(np.nanmax(err)),
            "pressure_error_rms": float(np.sqrt(np.nanmean(err**2))),
            "pressure_truth_refinement": int(truth["pressure"].shape[-2] // got.shape[-2])}


def _truth_pixels(field: xr.DataArray, index, rows, cols) -> np.ndarray:
    """Records ``index`` of an image truth at pixel ``rows`` x ``cols``, by label: on the
    whole image (``row``, ``col``) or on the DIC's sampled pixels (``row_sample``,
    ``col_sample``)."""
    _, row_dim, col_dim = field.dims
    return field.isel(time=index).sel({row_dim: rows, col_dim: cols}).values


def _dic_error(dic_path: Path, truth: xr.Dataset, pixel_size: float) -> dict[str, float]:
    with xr.open_dataset(dic_path) as dic:
        frame_interval = float(np.median(np.diff(dic["time"].values))) if dic.sizes["time"] > 1 else None
        times = dic["time"].values
        ydim, xdim = subset_dims(dic)
        cols = np.rint(dic[xdim].values / pixel_size - 0.5).astype(int)
        rows = np.rint(dic[ydim].values / pixel_size - 0.5).astype(int)
        u = dic["u"].values / pixel_size
        v = dic["v"].values / pixel_size
    interval = frame_interval or float(truth["time"].values[1] - truth["time"].values[0])
    index = np.rint(times / interval).astype(int)
    tu, tv = (_truth_pixels(truth[name], index, rows, cols)
              for name in ("displacement_x_image", "displacement_y_image"))
    err = np.hypot(u - tu, v - tv)
    ok = np.isfinite(err)
    still = ok & (np.hypot(tu, tv) < 0.05)
    return {
        "dic_rms_px": float(np.sqrt(np.mean(err[ok] ** 2))) if ok.any() else float("nan"),
        "dic_rms_still_px": float(np.sqrt(np.mean(err[still] ** 2))) if still.any() else float("nan"),
        "dic_points": int(ok.sum()),
    }


def _front_error(compaction_path: Path, truth: xr.Dataset, cell, threshold: float) -> dict[str, float]:
    from trackers.compaction import compacted_zone, front_depth

    with xr.open_dataset(compaction_path) as comp:
        times = comp["time"].values
        fronts = comp["front_depth"].values
        # the DIC sees no further than its last subset centre: a true front beyond it
        # counts as reaching it
        view_end = float(comp[subset_dims(comp)[1]].values[-1])
    interval = float(truth["time"].values[1] - truth["time"].values[0])
    index = np.rint(times / interval).astype(int)
    dx = cell.spacings[0]
    errors = []
    for k, front in zip(index, fronts):
        # one frame read at a time: the totals of a paper-scale truth are 1.8 GB
        ux = truth["total_displacement_x"].isel(time=k).values
        if np.isnan(ux).all():
            continue  # a frame the truth does not keep (truth_displacement_every)
        magnitude = np.hypot(ux, truth["total_displacement_y"].isel(time=k).values)
        # truth on the grid [x, y]; the zone functions take images [y, x]
        magnitude = np.nan_to_num(magnitude.T)
        zone = compacted_zone(magnitude, threshold, 0.01 / dx)
        true_front = min(front_depth(zone, cell.x, magnitude, threshold), view_end) \
            if zone.any() else np.nan
        if np.isfinite(front) and np.isfinite(true_front):
            errors.append(abs(front - true_front))
    return {"front_error_max_m": float(np.max(errors)) if errors else float("nan"),
            "front_frames": len(errors)}


def _rheology_error(rheology_path: Path, truth: xr.Dataset) -> dict[str, float]:
    with xr.open_dataset(rheology_path) as rheo:
        times = rheo["time"].values
        fits = {suffix: (rheo[f"alpha{suffix}"].values, rheo[f"threshold_gradient{suffix}"].values)
                for suffix in ("", "_mobilised") if f"alpha{suffix}" in rheo}
    index = np.rint(times / float(truth["time"].values[1] - truth["time"].values[0])).astype(int)
    true_alpha = truth["mobility"].values[index]
    # the bead flow's threshold where the truth has one (the interface's is higher)
    name = "flow_threshold_gradient" if "flow_threshold_gradient" in truth else "threshold_gradient"
    out = {"threshold_true_mean_Pa_per_m": float(np.nanmean(truth[name].values))}
    for suffix, (alpha, threshold) in fits.items():
        ok = np.isfinite(alpha) & np.isfinite(true_alpha) & (true_alpha > 0)
        out[f"alpha_frames{suffix}"] = int(ok.sum())
        if ok.any():
            out[f"alpha_median_ratio{suffix}"] = float(np.median(alpha[ok] / true_alpha[ok]))
        okt = np.isfinite(threshold)
        out[f"threshold_fit_median_Pa_per_m{suffix}"] = (
            float(np.median(threshold[okt])) if okt.any() else float("nan"))
    return out


def compare_with_truth(experiment, files: dict[str, Path], results: Path | None, *,
                       image_masks=None) -> dict[str, Any]:
    """Errors of every stage that ran, against the virtual experiment's truth.

    Parameters
    ----------
    experiment : VirtualExperiment
        The forward run (its ``truth.nc`` is read).
    files : dict
        Output files of the analysis run (keys ``dic``, ``compaction``, ``rheology``).
    results : Path or None
        The pressure file of the run.
    image_masks : array of bool, optional
        Channel segmented from the frames, ``(n_frames, rows, cols)``.

    Returns
    -------
    dict
        Numbers per stage and ``table``: rows ``(stage, measure, value)`` for the
        run summary.
    """
    out: dict[str, Any] = {}
    table: list[tuple[str, str, str]] = []
    cell = experiment.cell
    pixel_size = float(experiment.geometry.pixel_size_x)
    p_in = float(experiment.parameters.get("p_in", np.nan))
    with experiment.open_truth() as truth:
        if image_masks is not None:
            out.update(_mask_scores(image_masks, experiment.channel_masks_image))
            table.append(("segmentation", "channel mask IoU (mean over frames, pixels)",
                          f"{out['mask_iou_mean']:.4f}"))
            table.append(("segmentation", "channel mask IoU (min over frames, pixels)",
                          f"{out['mask_iou_min']:.4f}"))
        if results is not None and Path(results).exists():
            out.update(_pressure_error(Path(results), truth, p_in))
            which = f"truth averaged from its {out['pressure_truth_refinement']}x finer grid"
            table.append(("pressure", f"max abs(P − P_true) / p_in ({which})",
                          f"{out['pressure_error']:.2e}"))
            table.append(("pressure", "RMS abs(P − P_true) / p_in",
                          f"{out['pressure_error_rms']:.2e}"))
        if "dic" in files and Path(files["dic"]).exists():
            out.update(_dic_error(Path(files["dic"]), truth, pixel_size))
            table.append(("DIC", "displacement RMS, all points (px)", f"{out['dic_rms_px']:.4f}"))
            table.append(("DIC", "displacement RMS, points at rest (px)", f"{out['dic_rms_still_px']:.4f}"))
        if "compaction" in files and Path(files["compaction"]).exists():
            with xr.open_dataset(files["compaction"]) as comp:
                threshold = float(comp.attrs.get("displacement_threshold", pixel_size / 10))
            out.update(_front_error(Path(files["compaction"]), truth, cell, threshold))
            table.append(("compaction", "max front error (m)", f"{out['front_error_max_m']:.4f}"))
        if "rheology" in files and Path(files["rheology"]).exists():
            out.update(_rheology_error(Path(files["rheology"]), truth))
            for suffix, which in (("", "all-points fit (the project's reading of the paper)"),
                                  ("_mobilised", "mobilised-points fit")):
                if f"alpha_median_ratio{suffix}" in out:
                    table.append(("rheology", f"median α_fit / α_true, {which}",
                                  f"{out[f'alpha_median_ratio{suffix}']:.3f}"))
                if f"threshold_fit_median_Pa_per_m{suffix}" in out:
                    table.append(("rheology", f"median fitted ∇P_c (Pa/m), {which}",
                                  f"{out[f'threshold_fit_median_Pa_per_m{suffix}']:.4g}"))
            table.append(("rheology", "mean true ∇P_c of the bead flow (Pa/m)",
                          f"{out['threshold_true_mean_Pa_per_m']:.4g}"))
    out["table"] = table
    return out
