"""``study.nc``: the per-run scalars and curves of a study on labelled dimensions.

Built from the runs' stored files only (``compaction.nc``, ``rheology.nc``,
``analysis.nc``, ``patterns.nc``, ``results.nc``, ``truth_comparison.json``); nothing a
run stored is computed again. Each varied scene key becomes a dimension named by its
last part (``injection.p_in`` → ``p_in``, ``virtual.seed`` → ``seed``); curves are on
``time`` as well, with ``t_over_t_c`` beside them.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import xarray as xr

from .spec import StudySpec

__all__ = ["STUDY_FILE", "combine_study", "dimension_names"]

STUDY_FILE = "study.nc"

# (file, variable in the file, name in study.nc)
_CURVES = (
    ("compaction.nc", "front_depth", "front_depth"),
    ("rheology.nc", "alpha", "alpha"),
    ("rheology.nc", "threshold_gradient", "threshold_gradient"),
    ("rheology.nc", "alpha_mobilised", "alpha_mobilised"),
    ("rheology.nc", "threshold_gradient_mobilised", "threshold_gradient_mobilised"),
    ("rheology.nc", "direction_correlation_mean", "direction_correlation_mean"),
    ("analysis.nc", "depth_diffusing", "depth_diffusing"),
    ("analysis.nc", "depth_laplace", "depth_laplace"),
    ("analysis.nc", "depth_difference", "depth_difference"),
    ("patterns.nc", "fractal_dimension", "fractal_dimension"),
    ("patterns.nc", "channel_length", "channel_length"),
)
# scalars from file attributes: (file, attribute, name, units, long_name)
_ATTRS = (
    ("compaction.nc", "compaction_time", "compaction_time", "s", "compaction time t_c"),
    ("compaction.nc", "mean_front_speed", "mean_front_speed", "m s-1",
     "mean compaction-front speed up to t_c"),
    ("compaction.nc", "mean_front_speed_error", "mean_front_speed_error", "m s-1",
     "standard error of the mean front speed"),
)
# errors against a virtual truth: (key in truth_comparison.json, units, long_name)
_TRUTH = (
    ("mask_iou_min", "1", "channel mask IoU against the truth, worst frame"),
    ("pressure_error", "1", "max |P - P_true| / p_in"),
    ("dic_rms_still_px", "px", "DIC displacement RMS at points at rest"),
    ("front_error_max_m", "m", "largest compaction-front error"),
)


def dimension_names(vary) -> dict[str, str]:
    """``table.key`` -> dimension name: the key's last part unless two would clash."""
    short = {key: key.rpartition(".")[2] for key in vary}
    if len(set(short.values())) < len(short):
        return {key: key.replace(".", "_") for key in vary}
    return short


def _run_dataset(folder: Path) -> xr.Dataset:
    """The curves and scalars of one run, read from its stored files."""
    curves: dict[str, xr.DataArray] = {}
    scalars: dict[str, tuple] = {}
    opened: dict[str, xr.Dataset] = {}
    try:
        for name in {c[0] for c in _CURVES} | {a[0] for a in _ATTRS} | {"results.nc"}:
            if (folder / name).is_file():
                opened[name] = xr.open_dataset(folder / name)
        for file, var, out in _CURVES:
            if file in opened and var in opened[file]:
                curves[out] = opened[file][var].load().drop_vars(
                    [c for c in opened[file][var].coords if c != "time"])
        for file, attr, out, units, long_name in _ATTRS:
            value = float(opened[file].attrs.get(attr, math.nan)) if file in opened else math.nan
            scalars[out] = ((), value, {"units": units, "long_name": long_name})
        if "results.nc" in opened:
            res = opened["results.nc"]
            scalars["diffusivity0"] = ((), float(np.ravel(res["diffusivity"].values)[0]),
                                       {"units": "m2 s-1", "long_name": "diffusivity at t = 0"})
            scalars["length"] = ((), float(res.attrs.get("length", math.nan)),
                                 {"units": "m", "long_name": "cell length"})
        if "fractal_dimension" in curves:
            final = curves["fractal_dimension"].dropna("time")
            scalars["final_fractal_dimension"] = (
                (), float(final.values[-1]) if final.size else math.nan,
                {"units": "1", "long_name": "box-counting dimension of the final channel"})
    finally:
        for ds in opened.values():
            ds.close()
    truth_file = folder / "truth_comparison.json"
    truth = json.loads(truth_file.read_text()) if truth_file.is_file() else {}
    for key, units, long_name in _TRUTH:
        if key in truth:
            scalars[f"truth_{key}"] = ((), float(truth[key]), {"units": units, "long_name": long_name})
    ds = xr.Dataset(scalars)
    if curves:
        ds = xr.merge([ds, xr.Dataset(curves)], join="outer", compat="override",
                      combine_attrs="override")
    return ds


def combine_study(spec: StudySpec, output: Path) -> Path:
    """Write ``output/study.nc`` from the finished runs in ``output/runs``."""
    from ...io.checkpoint import read_manifest

    dims = dimension_names(spec.vary)
    parts, labels, names = [], [], []
    for run in spec.runs:
        folder = output / "runs" / run.name
        if read_manifest(folder).get("status") != "complete":
            continue
        parts.append(_run_dataset(folder))
        labels.append(run.labels)
        names.append(run.name)
    if not parts:
        raise ValueError(f"no run of the study in {output} has finished")
    # "override" keeps each variable's units and long name (the runs agree on them)
    combined = xr.concat(parts, dim="run", join="outer", data_vars="all", coords="minimal",
                         compat="override", combine_attrs="override")
    combined.attrs = {}
    combined = combined.assign_coords(run_name=("run", names))
    if dims:
        combined = combined.assign_coords({dims[k]: ("run", [lab[k] for lab in labels])
                                           for k in spec.vary})
        combined = combined.set_index(run=[dims[k] for k in spec.vary]).unstack("run")
    if "time" in combined.dims:
        combined["t_over_t_c"] = combined["time"] / combined["compaction_time"]
        combined["t_over_t_c"].attrs.update(units="1", long_name="time over the run's t_c")
        combined["time"].attrs.update(units="s", long_name="time since the start of injection")
    for key, dim in dims.items():
        combined[dim].attrs.update(long_name=f"scene value {key}",
                                   units=_units_of(key))
    from ...io.netcdf import write_dataset

    path = write_dataset(combined, output / STUDY_FILE, attrs={
        "title": f"study {spec.name}", "study_file": str(spec.path or ""),
        "runs": json.dumps(names)})
    return path


def _units_of(key: str) -> str:
    return {"injection.p_in": "Pa", "time.frame_interval": "s", "cell.length": "m",
            "cell.width": "m", "cell.spacing": "m", "cell.pixel_size": "m"}.get(key, "1")
