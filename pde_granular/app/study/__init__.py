"""Studies: many experiments, one figure.

A study file lists runs (scenes, or a base scene with a product of overrides);
:func:`run_study` runs those not finished, combines their stored files into
``study.nc`` on labelled dimensions, draws the paper's cross-experiment figures
from it and writes ``study.md``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from .combine import STUDY_FILE, combine_study
from .runner import run_study_members
from .spec import StudyError, StudyRun, StudySpec, load_study

__all__ = ["STUDY_FILE", "StudyError", "StudyRun", "StudySpec", "StudyResult", "combine_study",
           "load_study", "run_study"]


class StudyResult(dict):
    """``run name -> {"status", ...}`` plus the study's files as attributes."""

    study: Path
    figures: dict[str, Path]
    summary: Path


def run_study(path: str | Path, output: str | Path, *, scheduler: Any = None,
              progress: bool = True) -> StudyResult:
    """Run (or reuse) every member of a study, then combine, draw and summarise it."""
    import xarray as xr

    from .figures import save_study_figures
    from .summary import write_study_summary

    spec = load_study(path)
    output = Path(output)
    output.mkdir(parents=True, exist_ok=True)
    result = StudyResult(run_study_members(spec, output, scheduler=scheduler, progress=progress))
    result.study = combine_study(spec, output)
    with xr.open_dataset(result.study) as study:
        study.load()
    result.figures = save_study_figures(study, output)
    result.summary = write_study_summary(study, output / "study.md", name=spec.name)
    return result
