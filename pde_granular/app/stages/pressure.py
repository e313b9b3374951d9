"""Stage 3, the pressure: the PDE of a scene and the trackers that feed and store it.

The channel-mask tracker holds the masks of :mod:`.masks` at p_in frame by frame;
a velocity tracker feeds the transport terms only when the scene names a velocity
source; the storage tracker appends every stored frame to ``results.nc``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ...geometry import HeleShawCell
from ...io.checkpoint import solver_stats_from_extra
from ...io.schema import PRESSURE_ROUNDING
from ..scenes import Scene
from .masks import ChannelMasks

__all__ = ["LaplaceCache", "build_pde", "mask_tracker", "storage_tracker", "velocity_tracker"]


class LaplaceCache:
    """Steady pressure of a channel mask, solved once per distinct mask.

    Storage and profile analyses both ask for the Laplace field of the same frame;
    the solve (a sparse LU of the whole grid) is by far the costlier part.
    """

    def __init__(self, cell: HeleShawCell, p_in: float):
        self.cell, self.p_in = cell, p_in
        self._key: bytes | None = None
        self._value: np.ndarray | None = None
        self.solves = 0

    def __call__(self, mask) -> np.ndarray:
        from ...references.steady import steady_pressure

        mask = np.zeros(self.cell.shape, bool) if mask is None else np.asarray(mask, bool)
        key = np.packbits(mask).tobytes()
        if key != self._key:
            self._value = steady_pressure(self.cell, self.p_in, mask).data.copy()
            self._key = key
            self.solves += 1
        return self._value


def build_pde(scene: Scene, cell: HeleShawCell, plan: dict[str, bool]):
    """The pore-pressure PDE with exactly the terms the plan includes."""
    from ...pdes import PorePressurePDE

    m = scene.material
    transport = plan["advection"] or plan["compaction_source"]
    return PorePressurePDE(cell, scene.injection.p_in, m.diffusivity, porosity=m.porosity,
                           nonlinear=m.nonlinear,
                           velocity=np.zeros((2,) + cell.shape) if transport else None,
                           advection=plan["advection"], compaction=plan["compaction_source"])


def mask_tracker(eq, masks: ChannelMasks, scene: Scene, plan: dict[str, bool]):
    """The tracker that sets the channel mask of each frame (and the porosity)."""
    from trackers.channel_mask import ChannelMaskTracker

    return ChannelMaskTracker(masks.grid, scene.time.frame_interval, pde=eq,
                              update_porosity=plan["porosity_update"], edge_fractions=masks.edges)


def velocity_tracker(eq, scene: Scene, cell: HeleShawCell, dic: Any, experiment: Any):
    """The tracker that feeds the transport terms: the in-loop DIC or the model's truth."""
    from trackers.velocity import VelocityTracker, dic_velocity_on_grid

    n_frames = scene.time.n_frames
    if scene.material.velocity == "dic":
        def velocity_source(k, t):
            res = dic.last_result
            return None if res is None else dic_velocity_on_grid(res, cell)
    else:
        # the forward model's velocity, averaged from its finer grid onto the analysis grid
        truth_velocity = np.nan_to_num(experiment.on_grid(experiment.velocity, cell))

        def velocity_source(k, t):
            # the velocity of the frame starting at t_k ends at t_{k+1}
            return truth_velocity[min(k + 1, n_frames - 1)]
    return VelocityTracker(velocity_source, eq, scene.time.frame_interval)


def storage_tracker(eq, scene: Scene, cell: HeleShawCell, plan: dict[str, bool], path: Path,
                    point: Any = None):
    """The tracker appending pressure, mask, porosity, D (and the Laplace field) per frame."""
    from trackers.storage import PressureStorageTracker

    include = ["pressure", "channel_mask", "porosity", "diffusivity"]
    laplace = None
    if plan["laplace"]:
        include.append("laplace_pressure")
        laplace = LaplaceCache(cell, eq.p_in)
    attrs = {**scene.as_attrs(), "components": json.dumps(plan), "solver_name": "pending"}
    storage = PressureStorageTracker(
        path, eq, scene.time.frame_interval * scene.analyses.store_every,
        include=tuple(include), laplace=laplace, attrs=attrs,
        # float32 rounded within 2.5e-5 p_in, far below the discretisation error
        pressure_dtype="f4", pressure_rounding=PRESSURE_ROUNDING * eq.p_in,
        resume=None if point is None else (point.records["results.nc"], point.t))
    if point is not None:
        storage.solver_before = solver_stats_from_extra(point.extra)
    return storage
