"""The tables of a scene file, one frozen dataclass each, with their checks.

Every field carries its default and, in its metadata, what it must be (``kind``)
and the check of its value. :func:`table_from_dict` builds a table from the TOML
values and returns every problem found instead of stopping at the first, so a scene
reports all of them together. A table's own ``problems()`` holds the checks that
involve several of its fields; checks across tables are in the scene module.
"""

from __future__ import annotations

import math
from dataclasses import MISSING, dataclass, field, fields
from typing import Any, Callable

__all__ = [
    "AnalysesTable",
    "CellTable",
    "FramesTable",
    "InjectionTable",
    "MaterialTable",
    "SceneTable",
    "SolverTable",
    "TABLES",
    "TimeTable",
    "VirtualTable",
    "table_from_dict",
]


def _number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _whole(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


# kind -> (test, how the error names it)
_KINDS: dict[str, tuple[Callable[[Any], bool], str]] = {
    "positive": (lambda v: _number(v) and v > 0, "a positive, finite number"),
    "nonnegative": (lambda v: _number(v) and v >= 0, "a finite number >= 0"),
    "level": (lambda v: _number(v) and 0 <= v < 1, "a number in [0, 1) (a relative level)"),
    "number": (_number, "a finite number"),
    "fraction": (lambda v: _number(v) and 0 < v < 1, "a number strictly between 0 and 1"),
    "count": (lambda v: _whole(v) and v >= 1, "a whole number >= 1"),
    "whole": (_whole, "a whole number"),
    "bool": (lambda v: isinstance(v, bool), "true or false (a TOML boolean, not a string)"),
    "text": (lambda v: isinstance(v, str), "a string"),
}


def _field(default: Any, kind: str, *, optional: bool = False,
           choices: tuple[str, ...] | None = None, what: str | None = None) -> Any:
    return field(default=default, metadata={"kind": kind, "optional": optional,
                                            "choices": choices, "what": what})


def _check(table: str, name: str, value: Any, meta: dict[str, Any]) -> str | None:
    if value is None and meta["optional"]:
        return None
    if meta["choices"] is not None:
        if value not in meta["choices"]:
            return f"[{table}] {name} must be one of {meta['choices']}, got {value!r}"
        return None
    test, wanted = _KINDS[meta["kind"]]
    if not test(value):
        wanted = meta["what"] or wanted
        return f"[{table}] {name} must be {wanted}, got {value!r}"
    return None


def table_from_dict(cls: type, values: dict[str, Any]) -> tuple[Any, list[str]]:
    """A table of type ``cls`` from TOML values, and every problem found.

    Unknown keys and values of the wrong kind are problems; a table with problems is
    still returned, with defaults in place of the bad values, so that checks across
    tables can go on and report theirs too.
    """
    name = cls.table_name
    known = {f.name: f for f in fields(cls)}
    problems = [f"unknown key `{key}` in [{name}] (known: {', '.join(known)})"
                for key in values if key not in known]
    good: dict[str, Any] = {}
    for key, value in values.items():
        if key in known:
            problem = _check(name, key, value, known[key].metadata)
            if problem:
                problems.append(problem)
            else:
                good[key] = value
    table = cls(**good)
    problems += table.problems()
    return table, problems


class _Table:
    table_name = ""

    def problems(self) -> list[str]:
        return []

    def as_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class SceneTable(_Table):
    """``[scene]``: what the run is called and what it shows."""

    table_name = "scene"
    name: str = _field("unnamed", "text")
    description: str = _field("", "text")


@dataclass(frozen=True)
class CellTable(_Table):
    """``[cell]``: the Hele-Shaw cell [m] and the camera's pixel size [m/px]."""

    table_name = "cell"
    length: float = _field(0.70, "positive")
    width: float = _field(0.32, "positive")
    spacing: float = _field(0.002, "positive")
    gap: float = _field(0.001, "positive")
    pixel_size: float = _field(0.0007, "positive")


@dataclass(frozen=True)
class MaterialTable(_Table):
    """``[material]``: porosity, diffusivity and the transport terms of eq:airevolution."""

    table_name = "material"
    porosity: float = _field(0.56, "fraction")
    update_porosity: bool = _field(True, "bool")
    diffusivity: float | None = _field(None, "positive", optional=True)
    nonlinear: bool = _field(False, "bool")
    velocity: str = _field("none", "text", choices=("none", "dic", "truth"))
    advection: bool = _field(True, "bool")
    compaction: bool = _field(True, "bool")

    def problems(self) -> list[str]:
        if self.velocity != "none" and not (self.advection or self.compaction):
            return ["[material] a velocity source with advection = compaction = false has no effect"]
        return []


@dataclass(frozen=True)
class InjectionTable(_Table):
    """``[injection]``: the inlet overpressure [Pa]."""

    table_name = "injection"
    p_in: float = _field(100e3, "positive")


@dataclass(frozen=True)
class TimeTable(_Table):
    """``[time]``: the camera's frame interval [s] and the number of frames."""

    table_name = "time"
    frame_interval: float = _field(1e-3, "positive")
    n_frames: int = _field(100, "count")


@dataclass(frozen=True)
class FramesTable(_Table):
    """``[frames]``: where the channel comes from and the segmentation threshold."""

    table_name = "frames"
    source: str = _field("synthetic", "text", choices=("synthetic", "masks", "images", "virtual"))
    path: str = _field("", "text")
    seed: int = _field(0, "whole")
    advance: float = _field(1.0, "positive")
    threshold: float = _field(0.3, "fraction")

    @property
    def has_images(self) -> bool:
        return self.source in ("images", "virtual")


@dataclass(frozen=True)
class VirtualTable(_Table):
    """``[virtual]``: the forward model's rheology, grid, camera and random seed.

    Unset model entries take the forward model's defaults
    (:func:`pde_granular.virtual.run_virtual_experiment`). ``camera = "realistic"``
    films with the artefacts of a lab camera (black tracers, stuck beads, uneven and
    flickering light, shot and read noise, blur), each level a key below; ``"ideal"``
    is the renderer on which the 30 % rule is exact (only ``noise``, ``blur`` and
    ``bit_depth`` apply).
    """

    table_name = "virtual"
    camera: str = _field("realistic", "text", choices=("realistic", "ideal"))
    noise: float = _field(0.01, "nonnegative", what="a number >= 0 (read noise, fraction of full scale)")
    blur: float = _field(0.7, "nonnegative", what="a number >= 0 [px]")
    bit_depth: int = _field(8, "count")
    tracer_contrast: float = _field(1.3, "positive")
    stuck_fraction: float = _field(0.05, "level")
    vignetting: float = _field(0.2, "level")
    gradient: float = _field(0.1, "level")
    flicker: float = _field(0.02, "level")
    drift: float = _field(0.02, "level")
    full_well: float | None = _field(8000.0, "positive", optional=True)
    seed: int = _field(0, "whole")
    tracer_fraction: float = _field(0.1, "fraction")
    mobility: float | None = _field(None, "positive", optional=True)
    threshold_min: float | None = _field(None, "positive", optional=True)
    threshold_max: float | None = _field(None, "positive", optional=True)
    packing_limit: float | None = _field(None, "fraction", optional=True)
    fluidisation_time: float | None = _field(None, "positive", optional=True)
    refinement: int | None = _field(None, "count", optional=True)
    pressure_substeps: int | None = _field(None, "count", optional=True)
    compaction_diffusivity: float | None = _field(None, "nonnegative", optional=True,
                                                  what="a number >= 0 [m2/s]")
    solid_fraction_spread: float | None = _field(None, "nonnegative", optional=True)

    _MODEL = ("mobility", "threshold_min", "threshold_max", "packing_limit",
              "fluidisation_time", "refinement", "pressure_substeps", "compaction_diffusivity",
              "solid_fraction_spread")

    def problems(self) -> list[str]:
        if self.bit_depth not in (8, 10, 12, 14, 16):
            return [f"[virtual] bit_depth must be 8, 10, 12, 14 or 16, got {self.bit_depth!r}"]
        return []

    def make_camera(self):
        """The :class:`~pde_granular.virtual.camera.Camera` these keys describe."""
        from ...virtual.camera import Camera

        if self.camera == "ideal":
            return Camera.ideal(noise=self.noise, blur=self.blur, bit_depth=self.bit_depth)
        return Camera(tracer_contrast=self.tracer_contrast, stuck_fraction=self.stuck_fraction,
                      vignetting=self.vignetting, gradient=self.gradient, flicker=self.flicker,
                      drift=self.drift, read_noise=self.noise, full_well=self.full_well,
                      blur=self.blur, bit_depth=self.bit_depth)

    def model(self) -> dict[str, float]:
        """The forward-model entries the scene sets (the model's defaults otherwise)."""
        return {k: getattr(self, k) for k in self._MODEL if getattr(self, k) is not None}


@dataclass(frozen=True)
class SolverTable(_Table):
    """``[solver]``: the py-pde solver by name, its tolerance (relative to p_in) and step [s]."""

    table_name = "solver"
    name: str = _field("auto", "text")
    tolerance: float = _field(1e-4, "positive")
    dt: float | None = _field(None, "positive", optional=True)


@dataclass(frozen=True)
class AnalysesTable(_Table):
    """``[analyses]``: which analyses run, and the DIC subsets [px]."""

    table_name = "analyses"
    pressure: bool = _field(True, "bool")
    laplace: bool = _field(True, "bool")
    profiles: bool = _field(True, "bool")
    dic: bool = _field(False, "bool")
    strain: bool = _field(False, "bool")
    compaction: bool = _field(False, "bool")
    rheology: bool = _field(False, "bool")
    patterns: bool = _field(False, "bool")
    figures: bool = _field(True, "bool")
    store_every: int = _field(1, "count")
    # strain.nc: the variables the figures draw, or every strain of both displacements
    strain_variables: str = _field("figures", "text", choices=("figures", "all"))
    subset_radius: int = _field(20, "count", what="a whole number >= 1 px")
    subset_step: int = _field(3, "count", what="a whole number >= 1 px")
    scheduler: str = _field("", "text", what="'' (serial), 'local' or a scheduler address "
                            "such as 'tcp://host:8786'")
    block_size: int = _field(20, "count")

    # analyses that need the displacement field, hence DIC and camera frames
    NEEDS_DIC = ("strain", "compaction", "rheology")

    def wants_dic(self) -> bool:
        return self.dic or any(getattr(self, a) for a in self.NEEDS_DIC)


TABLES: dict[str, type] = {cls.table_name: cls for cls in (
    SceneTable, CellTable, MaterialTable, InjectionTable, TimeTable, FramesTable,
    VirtualTable, SolverTable, AnalysesTable)}

assert all(f.default is not MISSING for cls in TABLES.values() for f in fields(cls))
