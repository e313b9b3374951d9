"""Run the members of a study: serially or on Dask, each resumable, finished ones reused.

A member's folder is ``DIR/runs/NAME``. A finished run of the same scene is reused
without any work; an unfinished one is resumed; a finished run of another scene is
never overwritten (the study stops before any work and says which folder).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from ...io.checkpoint import MANIFEST_NAME, read_manifest
from ..client import get_client, import_distributed
from .spec import StudyError, StudyRun, StudySpec

__all__ = ["member_state", "run_study_members"]


def _same_scene(stored: Any, tables: dict[str, Any]) -> bool:
    return stored == json.loads(json.dumps(tables))


def member_state(run: StudyRun, folder: Path) -> str:
    """``"new"``, ``"complete"`` (reuse), ``"resume"`` or ``"conflict"`` for one member."""
    if not (folder / MANIFEST_NAME).is_file():
        return "new"
    manifest = read_manifest(folder)
    if not _same_scene(manifest.get("scene"), run.scene.tables):
        return "conflict"
    return "complete" if manifest.get("status") == "complete" else "resume"


def _run_member(tables: dict[str, Any], output: str, resume: bool) -> dict[str, Any]:
    """One member, in this process or on a worker; returns its status, never raises."""
    from ..pipeline import run_scene
    from ..scenes import scene_from_tables

    try:
        run_scene(scene_from_tables(tables, output), output, progress=False, resume=resume)
        return {"status": "complete"}
    except Exception as err:  # noqa: BLE001 - one failed member must not stop the others
        return {"status": "failed", "error": f"{type(err).__name__}: {err}"}


def run_study_members(spec: StudySpec, output: Path, *, scheduler: Any = None,
                      progress: bool = True) -> dict[str, dict[str, Any]]:
    """Run every member that is not finished; returns ``name -> {"status", ...}``."""
    folders = {run.name: output / "runs" / run.name for run in spec.runs}
    states = {run.name: member_state(run, folders[run.name]) for run in spec.runs}
    conflicts = [str(folders[n]) for n, s in states.items() if s == "conflict"]
    if conflicts:
        raise StudyError("these folders hold finished runs of other scenes and are never "
                         f"overwritten: {', '.join(conflicts)}; choose another study output")
    outcome = {name: {"status": "complete", "reused": True}
               for name, state in states.items() if state == "complete"}
    todo = [run for run in spec.runs if states[run.name] != "complete"]
    with get_client(scheduler) as client:
        if client is None:
            from tqdm.auto import tqdm

            for run in tqdm(todo, disable=not progress or not todo, desc="study", unit="run"):
                outcome[run.name] = _run_member(run.scene.tables, os.fspath(folders[run.name]),
                                                states[run.name] == "resume")
        else:
            distributed = import_distributed()
            futures = {client.submit(_run_member, run.scene.tables, os.fspath(folders[run.name]),
                                     states[run.name] == "resume", pure=False): run.name
                       for run in todo}
            for future in distributed.as_completed(futures):
                outcome[futures[future]] = future.result()
    return outcome
