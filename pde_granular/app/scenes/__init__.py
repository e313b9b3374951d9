"""Scene files: what a run simulates and analyses, declared in TOML.

A scene has the tables ``[scene]``, ``[cell]``, ``[material]``, ``[injection]``,
``[time]``, ``[frames]``, ``[solver]`` and ``[analyses]``. Every key is checked before
any work starts; unknown keys, missing inputs and unphysical values are reported
together in one error.
"""

from __future__ import annotations

import copy
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

__all__ = ["Scene", "SceneError", "load_scene", "default_scene_path", "scene_from_tables"]

# allowed keys and their defaults, per table
_SCHEMA: dict[str, dict[str, Any]] = {
    "scene": {"name": "unnamed", "description": ""},
    "cell": {"length": 0.70, "width": 0.32, "spacing": 0.002, "gap": 0.001, "pixel_size": 0.0007},
    "material": {"porosity": 0.56, "update_porosity": True, "diffusivity": None,
                 "nonlinear": False, "velocity": "none", "advection": True,
                 "compaction": True},
    "injection": {"p_in": 100e3},
    "time": {"frame_interval": 1e-3, "n_frames": 100},
    "frames": {"source": "synthetic", "path": "", "seed": 0, "advance": 1.0,
               "threshold": 0.3},
    "virtual": {"eta": 2.0, "growth_rate": 4.0, "noise": 0.01, "blur": 0.0,
                "bit_depth": 8, "seed": 0, "tracer_fraction": 0.1,
                "threshold_mean": None, "threshold_width": None},
    "solver": {"name": "auto", "tolerance": 1e-4, "dt": None},
    "analyses": {"pressure": True, "laplace": True, "profiles": True, "dic": False,
                 "strain": False, "compaction": False, "rheology": False,
                 "patterns": False, "figures": True, "store_every": 1,
                 "subset_radius": 20, "subset_step": 3, "scheduler": "",
                 "block_size": 20},
}
_SOURCES = ("synthetic", "masks", "images", "virtual")
_VELOCITY_SOURCES = ("none", "dic", "truth")
# analyses that need the displacement field, hence DIC and camera frames
_NEEDS_DIC = ("strain", "compaction", "rheology")


class SceneError(ValueError):
    """A scene file that cannot run; the message lists every problem found."""


@dataclass
class Scene:
    """A validated scene: ``tables[name][key]`` with defaults filled in."""

    tables: dict[str, dict[str, Any]]
    path: Path | None = None

    def __getitem__(self, table: str) -> dict[str, Any]:
        return self.tables[table]

    @property
    def name(self) -> str:
        return str(self.tables["scene"]["name"])

    def as_attrs(self) -> dict[str, Any]:
        """Flat ``table_key -> value`` dict for NetCDF global attributes."""
        return {f"scene_{t}_{k}": ("" if v is None else v)
                for t, keys in self.tables.items() for k, v in keys.items()}


def default_scene_path() -> Path:
    """Path of the embedded default scene."""
    return Path(str(resources.files("pde_granular.app.scenes") / "default.toml"))


def load_scene(path: str | Path | None = None, **overrides: Any) -> Scene:
    """Read and validate a scene; ``None`` gives the embedded default.

    ``overrides`` are ``table__key=value`` pairs applied after reading (e.g.
    ``time__n_frames=20``), validated like the file itself.
    """
    path = default_scene_path() if path is None else Path(path)
    if not path.is_file():
        raise SceneError(f"scene file {path} does not exist")
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise SceneError(f"scene file {path} is not valid TOML: {err}") from err
    for key, value in overrides.items():
        table, _, name = key.partition("__")
        raw.setdefault(table, {})[name] = value
    return Scene(_validate(raw, path), path)


def _check_frames(folder: Path, n_frames: Any, source: str) -> list[str]:
    """Open the film (headers only) so that size and count errors come up front."""
    from trackers.frames import FrameSource

    try:
        frames = FrameSource(folder)
    except (OSError, ValueError, TypeError) as err:
        return [f"[frames] path: {err}"]
    if isinstance(n_frames, int) and len(frames) < n_frames:
        return [f"[time] n_frames = {n_frames} exceeds the {len(frames)} {source} in {folder}"]
    return []


def scene_from_tables(tables: dict[str, Any], origin: str | Path = "stored scene") -> Scene:
    """Validate a scene given as plain tables (e.g. from a run's manifest)."""
    return Scene(_validate(copy.deepcopy(dict(tables)), Path(origin)), None)


def _validate(raw: dict[str, Any], path: Path) -> dict[str, dict[str, Any]]:
    problems: list[str] = []
    tables = copy.deepcopy(_SCHEMA)
    for table, values in raw.items():
        if table not in _SCHEMA:
            problems.append(f"unknown table [{table}] (known: {', '.join(_SCHEMA)})")
            continue
        if not isinstance(values, dict):
            problems.append(f"[{table}] must be a table")
            continue
        for key, value in values.items():
            if key not in _SCHEMA[table]:
                problems.append(
                    f"unknown key `{key}` in [{table}] (known: {', '.join(_SCHEMA[table])})"
                )
            else:
                tables[table][key] = value

    def positive(table: str, key: str, allow_none: bool = False) -> None:
        value = tables[table][key]
        if value is None and allow_none:
            return
        if not isinstance(value, (int, float)) or isinstance(value, bool) or not value > 0:
            problems.append(f"[{table}] {key} must be a positive number, got {value!r}")

    for key in ("length", "width", "spacing", "gap", "pixel_size"):
        positive("cell", key)
    positive("injection", "p_in")
    positive("time", "frame_interval")
    positive("material", "diffusivity", allow_none=True)
    phi = tables["material"]["porosity"]
    if not isinstance(phi, (int, float)) or not 0 < phi < 1:
        problems.append(f"[material] porosity must lie strictly between 0 and 1, got {phi!r}")
    n = tables["time"]["n_frames"]
    if not isinstance(n, int) or isinstance(n, bool) or n < 1:
        problems.append(f"[time] n_frames must be a whole number >= 1, got {n!r}")
    every = tables["analyses"]["store_every"]
    if not isinstance(every, int) or every < 1:
        problems.append(f"[analyses] store_every must be a whole number >= 1, got {every!r}")
    source = tables["frames"]["source"]
    if source not in _SOURCES:
        problems.append(f"[frames] source must be one of {_SOURCES}, got {source!r}")
    elif source in ("masks", "images"):
        given = str(tables["frames"]["path"])
        folder = Path(given)
        if not folder.is_absolute():
            folder = path.parent / folder
        tables["frames"]["path"] = str(folder)
        if not given or not folder.exists():
            problems.append(f"[frames] path: the {source} folder {folder} does not exist")
        else:
            problems.extend(_check_frames(folder, tables["time"]["n_frames"], source))
    analyses = tables["analyses"]
    for key in ("subset_radius", "subset_step"):
        v = analyses[key]
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            problems.append(f"[analyses] {key} must be a whole number >= 1 px, got {v!r}")
    if not isinstance(analyses["scheduler"], str):
        problems.append("[analyses] scheduler must be '' (serial), 'local' or a scheduler "
                        f"address such as 'tcp://host:8786', got {analyses['scheduler']!r}")
    if not isinstance(analyses["block_size"], int) or analyses["block_size"] < 1:
        problems.append(f"[analyses] block_size must be a whole number >= 1, got {analyses['block_size']!r}")
    velocity = tables["material"]["velocity"]
    if velocity not in _VELOCITY_SOURCES:
        problems.append(f"[material] velocity must be one of {_VELOCITY_SOURCES}, got {velocity!r}")
    has_images = source in ("images", "virtual")
    wants_dic = analyses["dic"] or velocity == "dic" or any(analyses[a] for a in _NEEDS_DIC)
    if wants_dic and not has_images:
        needing = [a for a in ("dic",) + _NEEDS_DIC if analyses[a]] + (
            ["material.velocity = 'dic'"] if velocity == "dic" else [])
        problems.append(
            f"{', '.join(needing)} need displacements from camera frames, but [frames] "
            f"source = {source!r} has no images; use 'images' or 'virtual'"
        )
    if velocity == "truth" and source != "virtual":
        problems.append("[material] velocity = 'truth' needs [frames] source = 'virtual'")
    if tables["material"]["nonlinear"] and velocity != "none":
        pass  # allowed: the flux form and the transport terms combine
    if velocity != "none" and not (tables["material"]["advection"] or tables["material"]["compaction"]):
        problems.append("[material] a velocity source with advection = compaction = false has no effect")
    if problems:
        raise SceneError(f"scene {path} cannot run:\n  - " + "\n  - ".join(problems))
    return tables
