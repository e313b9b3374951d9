"""Scene files: what a run simulates and analyses, declared in TOML.

A scene has the tables ``[scene]``, ``[cell]``, ``[material]``, ``[injection]``,
``[time]``, ``[frames]``, ``[solver]`` and ``[analyses]``. Every key is checked before
any work starts; unknown keys, missing inputs and unphysical values are reported
together in one error.
"""

from __future__ import annotations

import copy
import tomllib
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path
from typing import Any

from .tables import (
    TABLES,
    AnalysesTable,
    CellTable,
    FramesTable,
    InjectionTable,
    MaterialTable,
    SceneTable,
    SolverTable,
    TimeTable,
    VirtualTable,
    table_from_dict,
)

__all__ = ["Scene", "SceneError", "load_scene", "default_scene_path", "scene_from_tables"]


class SceneError(ValueError):
    """A scene file that cannot run; the message lists every problem found."""


@dataclass(frozen=True)
class Scene:
    """A validated scene: one typed table per TOML table (see :mod:`.tables`).

    ``scene.cell.length`` reads a value; ``scene.tables`` gives the plain
    ``{table: {key: value}}`` form stored in manifests, and ``scene["cell"]`` one
    table of it.
    """

    scene: SceneTable
    cell: CellTable
    material: MaterialTable
    injection: InjectionTable
    time: TimeTable
    frames: FramesTable
    virtual: VirtualTable
    solver: SolverTable
    analyses: AnalysesTable
    path: Path | None = None

    @property
    def tables(self) -> dict[str, dict[str, Any]]:
        return {name: getattr(self, name).as_dict() for name in TABLES}

    def __getitem__(self, table: str) -> dict[str, Any]:
        return getattr(self, table).as_dict()

    @property
    def name(self) -> str:
        return self.scene.name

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
    return _validate(raw, path, path)


def scene_from_tables(tables: dict[str, Any], origin: str | Path = "stored scene") -> Scene:
    """Validate a scene given as plain tables (e.g. from a run's manifest)."""
    return _validate(copy.deepcopy(dict(tables)), Path(origin), None)


# how far the pixel size given in [cell] may differ from the one the image implies
PIXEL_SIZE_TOLERANCE = 0.03


def _check_frames(folder: Path, n_frames: int, source: str):
    """Open the film (headers only) so that size and count errors come up front;
    returns the opened source (None when it cannot be used) and the problems."""
    from trackers.frames import FrameSource

    try:
        frames = FrameSource(folder)
    except (OSError, ValueError, TypeError) as err:
        return None, [f"[frames] path: {err}"]
    if len(frames) < n_frames:
        return frames, [f"[time] n_frames = {n_frames} exceeds the {len(frames)} {source} in {folder}"]
    return frames, []


def _resolve_frames_path(frames: FramesTable, base: Path, n_frames: int):
    """A masks or images path made absolute (relative to the scene file) and checked;
    returns the table, the opened film (or None) and the problems."""
    if frames.source not in ("masks", "images"):
        return frames, None, []
    given = frames.path
    folder = Path(given)
    if not folder.is_absolute():
        folder = base.parent / folder
    frames = replace(frames, path=str(folder))
    if not given or not folder.exists():
        return frames, None, [f"[frames] path: the {frames.source} folder or file {folder} "
                              "does not exist"]
    film, problems = _check_frames(folder, n_frames, frames.source)
    return frames, film, problems


def _film_calibration(tables: dict[str, Any], raw: dict[str, Any], film) -> list[str]:
    """Frame interval and pixel size from the film where the scene leaves them out,
    and a check of those it gives against the image, before any work starts. The
    packing may lie anywhere in the frames: the run reads its window
    (:func:`trackers.packing_region`)."""
    from trackers.calibration import CalibrationError, calibrate_film

    given_time = raw.get("time", {}) if isinstance(raw.get("time"), dict) else {}
    if "frame_interval" not in given_time and film.frame_interval is not None:
        # the recording's own rate; a scene that gives frame_interval overrides it
        tables["time"] = replace(tables["time"], frame_interval=float(film.frame_interval))
    cell = tables["cell"]
    given_cell = raw.get("cell", {}) if isinstance(raw.get("cell"), dict) else {}
    given = cell.pixel_size if "pixel_size" in given_cell else None
    try:
        calibration = calibrate_film(film.raw(0), cell.length, cell.width, given,
                                     PIXEL_SIZE_TOLERANCE)
    except CalibrationError as err:
        return [f"[cell] {err}; correct pixel_size or the cell's length and width, or leave "
                "pixel_size out to take it from the image"]
    except ValueError as err:
        return [f"[frames] path: frame 0 of {film.path}: {err}"]
    if given is None:
        tables["cell"] = replace(cell, pixel_size=calibration.pixel_size)
    return []


def _check_cell(tables: dict[str, Any]) -> list[str]:
    """The grid must fit the cell; a film must match the cell at its pixel size."""
    from ...geometry import HeleShawCell

    c = tables["cell"]
    try:
        cell = HeleShawCell(length=c.length, width=c.width, spacing=c.spacing, gap=c.gap,
                            pixel_size=c.pixel_size)
    except ValueError as err:
        return [f"[cell] {err}"]
    frames = tables["frames"]
    if frames.source not in ("masks", "images") or not Path(frames.path).exists():
        return []
    from trackers.calibration import packing_region
    from trackers.frames import FrameSource

    try:
        source = FrameSource(frames.path)
        # a film is read through the packing's window; masks span the packing
        shape = packing_region(source.raw(0)).shape if frames.source == "images" else source.shape
        cell.check_image_shape(shape, f"the {frames.source} in {frames.path}")
    except (OSError, ValueError, TypeError) as err:
        return [f"[frames] {err}"]
    return []


def _check_masks(frames: FramesTable, n_frames: int) -> list[str]:
    """Every mask of a mask folder readable, finite, and marking the channel (not the
    packing) as nonzero; masks are small, so reading them all up front is cheap."""
    if frames.source != "masks" or not Path(frames.path).is_dir():
        return []
    from trackers.frames import FrameSource

    try:
        source = FrameSource(frames.path)
        first = None
        for k in range(min(n_frames, len(source))):
            mask = source[k] > 0  # validates: unreadable files and NaN pixels raise
            first = mask if first is None else first
    except (OSError, ValueError, TypeError) as err:
        return [f"[frames] mask folder {frames.path}: {err}"]
    if first is not None and first.mean() > 0.5:
        return [f"[frames] mask 0 of {frames.path} marks {100 * first.mean():.0f} % of the "
                "packing as channel: the masks look inverted (nonzero must mark the channel, "
                "zero the packing)"]
    return []


def _check_solver(solver: SolverTable) -> list[str]:
    from ..solver_choice import usable_solvers

    known = ["auto"] + usable_solvers()
    if solver.name not in known:
        return [f"[solver] name must be one of {known}, got {solver.name!r}"]
    return []


def _across_tables(tables: dict[str, Any]) -> list[str]:
    """Checks that involve more than one table."""
    frames, material, analyses = tables["frames"], tables["material"], tables["analyses"]
    problems = (_check_cell(tables) + _check_solver(tables["solver"])
                + _check_masks(frames, tables["time"].n_frames))
    if tables["time"].n_frames < 2:
        problems.append(f"[time] n_frames must be at least 2 (a film of one frame shows no "
                        f"change), got {tables['time'].n_frames}")
    if (analyses.wants_dic() or material.velocity == "dic") and not frames.has_images:
        needing = [a for a in ("dic",) + analyses.NEEDS_DIC if getattr(analyses, a)] + (
            ["material.velocity = 'dic'"] if material.velocity == "dic" else [])
        problems.append(
            f"{', '.join(needing)} need displacements from camera frames, but [frames] "
            f"source = {frames.source!r} has no images; use 'images' or 'virtual'")
    if material.velocity == "truth" and frames.source != "virtual":
        problems.append("[material] velocity = 'truth' needs [frames] source = 'virtual'")
    return problems


def _validate(raw: dict[str, Any], origin: Path, path: Path | None) -> Scene:
    problems: list[str] = []
    tables: dict[str, Any] = {}
    for name, values in raw.items():
        if name not in TABLES:
            problems.append(f"unknown table [{name}] (known: {', '.join(TABLES)})")
        elif not isinstance(values, dict):
            problems.append(f"[{name}] must be a table")
    for name, cls in TABLES.items():
        values = raw.get(name, {})
        tables[name], found = table_from_dict(cls, values if isinstance(values, dict) else {})
        problems += found
    tables["frames"], film, found = _resolve_frames_path(tables["frames"], origin,
                                                          tables["time"].n_frames)
    problems += found
    if film is not None and not found and tables["frames"].source == "images":
        problems += _film_calibration(tables, raw, film)
    problems += _across_tables(tables)
    if problems:
        raise SceneError(f"scene {origin} cannot run:\n  - " + "\n  - ".join(problems))
    return Scene(**tables, path=path)
