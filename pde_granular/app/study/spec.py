"""A study file: which runs make up a study, each a scene with its labels.

Layout (TOML)::

    [study]
    name = "paper pressures"        # optional
    scene = "base.toml"             # or: scenes = ["a.toml", "b.toml"]
    [study.vary]                    # optional: the product of these values
    "injection.p_in" = [50e3, 150e3, 250e3]
    "virtual.seed" = [0, 1, 2]
    [study.set]                     # optional: applied to every run
    "time.n_frames" = 200

Every run is validated before any of them starts; all problems are reported together.
"""

from __future__ import annotations

import itertools
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..scenes import Scene, SceneError, default_scene_path, load_scene

__all__ = ["StudyError", "StudyRun", "StudySpec", "load_study"]


class StudyError(ValueError):
    """A study file that cannot run; the message lists every problem found."""


@dataclass(frozen=True)
class StudyRun:
    """One run of a study: its scene, its folder name and the values that label it."""

    name: str
    scene: Scene
    labels: dict[str, Any] = field(default_factory=dict)  # "table.key" -> value


@dataclass(frozen=True)
class StudySpec:
    """A validated study: its name, the varied keys and the runs in grid order."""

    name: str
    vary: dict[str, list[Any]]
    runs: list[StudyRun]
    path: Path | None = None


def _label(key: str, value: Any) -> str:
    short = key.rpartition(".")[2]
    text = f"{value:g}" if isinstance(value, float) else str(value)
    return f"{short}={text}"


def _override_name(key: str) -> tuple[str, str]:
    table, _, name = key.partition(".")
    if not table or not name:
        raise StudyError(f"study key {key!r} must be written 'table.key' (e.g. 'injection.p_in')")
    return table, name


def load_study(path: str | Path) -> StudySpec:
    """Read and validate a study file (see the module description)."""
    path = Path(path)
    if not path.is_file():
        raise StudyError(f"study file {path} does not exist")
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise StudyError(f"study file {path} is not valid TOML: {err}") from err
    table = raw.get("study")
    if not isinstance(table, dict):
        raise StudyError(f"study file {path} needs a [study] table")
    unknown = set(table) - {"name", "scene", "scenes", "vary", "set"}
    problems = [f"unknown key `{k}` in [study] (known: name, scene, scenes, vary, set)"
                for k in sorted(unknown)]
    scenes = table.get("scenes", [table["scene"]] if "scene" in table else [None])
    if "scene" in table and "scenes" in table:
        problems.append("[study] gives both `scene` and `scenes`: choose one")
    vary = {str(k): v for k, v in (table.get("vary") or {}).items()}
    for key, values in vary.items():
        if not isinstance(values, list) or not values:
            problems.append(f"[study.vary] {key!r} needs a non-empty list of values, got {values!r}")
    fixed = dict(table.get("set") or {})
    if problems:
        raise StudyError(f"study {path} cannot run:\n  - " + "\n  - ".join(problems))
    runs = _runs(path, scenes, vary, fixed)
    return StudySpec(str(table.get("name", path.stem)), vary, runs, path)


def _runs(path: Path, scenes: list, vary: dict[str, list], fixed: dict[str, Any]) -> list[StudyRun]:
    problems: list[str] = []
    runs: list[StudyRun] = []
    combos = list(itertools.product(*vary.values())) if vary else [()]
    for scene_entry in scenes:
        scene_path = default_scene_path() if scene_entry is None else Path(scene_entry)
        if not scene_path.is_absolute():
            scene_path = path.parent / scene_path
        for combo in combos:
            labels = dict(zip(vary, combo))
            try:
                overrides = {"__".join(_override_name(k)): v for k, v in {**fixed, **labels}.items()}
                scene = load_scene(scene_path, **overrides)
            except (SceneError, StudyError) as err:
                problems.append(f"{scene_path.name} with {labels}: {err}")
                continue
            parts = ([scene_path.stem] if len(scenes) > 1 else []) + [
                _label(k, v) for k, v in labels.items()]
            runs.append(StudyRun("_".join(parts) or scene_path.stem, scene, labels))
    names = [r.name for r in runs]
    if len(set(names)) != len(names):
        problems.append("two runs of the study would share a folder name; vary distinct values")
    if problems:
        raise StudyError(f"study {path} cannot run:\n  - " + "\n  - ".join(problems))
    return runs
