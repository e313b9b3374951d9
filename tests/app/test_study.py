"""A study of two pressures x two seeds: the combined file equals the runs' own files,
the figures and summary are written, and a second call does no work."""

from __future__ import annotations

import json

import numpy as np
import pytest
import xarray as xr

from pde_granular.app.study import StudyError, load_study, run_study
from pde_granular.app.study.figures import fit_alpha, fit_threshold

STUDY = """
[study]
name = "small"
[study.vary]
"injection.p_in" = [100e3, 200e3]
"virtual.seed" = [0, 1]
[study.set]
"cell.length" = 0.2
"cell.width" = 0.1
"cell.spacing" = 0.005
"cell.pixel_size" = 0.0025
"time.n_frames" = 8
"analyses.subset_radius" = 6
"analyses.subset_step" = 4
"analyses.patterns" = true
"analyses.figures" = false
"""


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    folder = tmp_path_factory.mktemp("study")
    path = folder / "study.toml"
    path.write_text(STUDY)
    out = folder / "out"
    return path, out, run_study(path, out, progress=False)


def test_every_member_ran_and_is_labelled(study):
    path, out, result = study
    assert sorted(result) == ["p_in=100000_seed=0", "p_in=100000_seed=1",
                              "p_in=200000_seed=0", "p_in=200000_seed=1"]
    assert all(r["status"] == "complete" for r in result.values())
    with xr.open_dataset(result.study) as ds:
        assert dict(ds.sizes)["p_in"] == 2 and dict(ds.sizes)["seed"] == 2
        assert ds["p_in"].attrs["units"] == "Pa"
        for name in ds.data_vars:
            assert "units" in ds[name].attrs, name


def test_combined_values_equal_the_runs_files(study):
    path, out, result = study
    with xr.open_dataset(result.study) as ds:
        for p_in in (100e3, 200e3):
            for seed in (0, 1):
                run = out / "runs" / f"p_in={p_in:g}_seed={seed}"
                sub = ds.sel(p_in=p_in, seed=seed)
                assert str(sub["run_name"].values) == run.name
                with xr.open_dataset(run / "compaction.nc") as comp:
                    got = sub["front_depth"].sel(time=comp["time"]).values
                    np.testing.assert_array_equal(got, comp["front_depth"].values)
                    np.testing.assert_equal(float(sub["compaction_time"]),
                                            float(comp.attrs["compaction_time"]))
                with xr.open_dataset(run / "rheology.nc") as rheo:
                    np.testing.assert_array_equal(sub["alpha"].sel(time=rheo["time"]).values,
                                                  rheo["alpha"].values)
                with xr.open_dataset(run / "patterns.nc") as pat:
                    finite = pat["fractal_dimension"].dropna("time").values
                    final = finite[-1] if finite.size else np.nan  # too small to count
                    np.testing.assert_equal(float(sub["final_fractal_dimension"]), final)
                truth = json.loads((run / "truth_comparison.json").read_text())
                assert float(sub["truth_pressure_error"]) == truth["pressure_error"]


def test_figures_and_summary_are_written(study):
    path, out, result = study
    assert {"fig_study_H_front", "fig_study_frontC_alpha", "fig_study_frontD_threshold",
            "fig_study_B_depths", "fig_study_G_direction", "fig_study_fractal"} <= set(result.figures)
    for png in result.figures.values():
        assert png.stat().st_size > 1000
    text = result.summary.read_text()
    assert "| 100 | 2 |" in text and "| 200 | 2 |" in text


def test_a_second_call_does_no_work(study, monkeypatch):
    path, out, _ = study
    import pde_granular.app.pipeline as pipeline

    def refuse(*args, **kwargs):
        raise AssertionError("a finished run of the study was run again")

    monkeypatch.setattr(pipeline, "run_scene", refuse)
    before = {p: p.stat().st_mtime_ns for p in (out / "runs").rglob("*.nc")}
    again = run_study(path, out, progress=False)
    assert all(r.get("reused") for r in again.values())
    assert {p: p.stat().st_mtime_ns for p in (out / "runs").rglob("*.nc")} == before


def test_a_bad_study_is_reported_before_any_run(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text('[study]\nscene = "nowhere.toml"\n[study.vary]\n"injection.p_in" = []\n')
    with pytest.raises(StudyError, match="needs a non-empty list"):
        load_study(path)
    path.write_text('[study]\n[study.vary]\n"injection.p_in" = [-1.0, 1e5]\n')
    with pytest.raises(StudyError, match="p_in must be a positive"):
        load_study(path)


def test_the_collapsed_fits_recover_known_laws():
    s = np.linspace(0.05, 3, 60)
    a, big_a, b = 9.8e-7, 4.168e-6, 1.61
    alpha = np.where(s < 1, a * s, big_a * np.exp(-b * s))
    f = fit_alpha(s, alpha)
    assert f["a"] == pytest.approx(a, rel=1e-12) and f["b"] == pytest.approx(b, rel=1e-9)
    assert f["A"] == pytest.approx(big_a, rel=1e-9)
    c = 1.5e5
    g = fit_threshold(s, c / np.sqrt(s))
    assert g["c"] == pytest.approx(c, rel=1e-12)
