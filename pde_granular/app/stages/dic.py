"""Stage 4, the DIC: trackers that correlate the film during the run and store it.

In-loop DIC correlates frame ``k−1`` with frame ``k`` as the run reaches frame ``k``;
with a scheduler the whole film is correlated on Dask first and replayed frame by
frame, so that strain, compaction and velocity trackers see the same thing either
way. The region of interest of each frame is the material region of the channel
masks made once in :mod:`.masks`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ...geometry import HeleShawCell
from ..scenes import Scene
from .film import Film
from .masks import ChannelMasks

__all__ = ["DICStage", "dic_trackers"]


@dataclass
class DICStage:
    """The DIC trackers of a run, the files they write and the time spent up front."""

    dic: Any = None
    trackers: list = field(default_factory=list)
    writers: dict[str, Any] = field(default_factory=dict)  # file name -> tracker
    files: dict[str, Path] = field(default_factory=dict)
    seconds: float = 0.0  # distributed correlation, before the run


def _correlation_tracker(scene: Scene, cell: HeleShawCell, film: Film, masks: ChannelMasks,
                         output: Path, stage: DICStage, *, reuse: bool, progress: bool):
    a, frame_interval = scene.analyses, scene.time.frame_interval
    if not a.scheduler:
        from trackers.dic_tracker import DICTracker

        stage.files["dic"] = output / "dic.nc"
        return DICTracker(film.frames, frame_interval, cell, output / "dic.nc",
                          subset_radius=a.subset_radius, step=a.subset_step,
                          roi=masks.material_region)
    # correlate the whole film first, distributed; the trackers then replay it
    from trackers.dic_replay import DICReplayTracker

    from ..distributed import correlate_sequence

    t0 = time.perf_counter()
    # a film read through the packing's window travels as its frames, not its path
    dic_path = correlate_sequence(
        film.path if film.region is None else film.frames, output / "dic_job", frame_interval, cell, block_size=a.block_size,
        scheduler=a.scheduler, subset_radius=a.subset_radius, step=a.subset_step,
        roi=~masks.image, progress=progress, resume=reuse)
    stage.seconds = time.perf_counter() - t0
    stage.files["dic"] = Path(dic_path)
    return DICReplayTracker(dic_path, frame_interval)


def dic_trackers(scene: Scene, cell: HeleShawCell, plan: dict[str, bool], film: Film,
                 masks: ChannelMasks, output: Path, *, point: Any = None, reuse: bool = False,
                 progress: bool = True) -> DICStage:
    """DIC, strain and compaction trackers of a run, resumed at ``point`` if given."""
    stage = DICStage()
    dic = _correlation_tracker(scene, cell, film, masks, output, stage, reuse=reuse,
                               progress=progress)
    stage.dic = dic
    stage.trackers.append(dic)
    stage.writers["dic.nc"] = dic
    if plan["strain"]:
        from trackers.dic_tracker import StrainTracker

        from ...io.schema import STRAIN_FIGURE_VARIABLES

        include = None if scene.analyses.strain_variables == "all" else STRAIN_FIGURE_VARIABLES
        stage.writers["strain.nc"] = StrainTracker(dic, output / "strain.nc", include=include)
        stage.files["strain"] = output / "strain.nc"
    if plan["compaction_zone"]:
        from trackers.analysis_trackers import CompactionTracker

        # the paper's threshold is a tenth of a pixel (70 µm at 0.7 mm/px);
        # t_c: the front reaches the DIC's outlet edge (subsets cannot reach the wall;
        # the tracker takes the subset radius from the DIC tracker)
        stage.writers["compaction.nc"] = CompactionTracker(
            dic, output / "compaction.nc", threshold=cell.pixel_size / 10,
            interrupts=scene.time.frame_interval)
        stage.files["compaction"] = output / "compaction.nc"
    stage.trackers += [w for name, w in stage.writers.items() if name != "dic.nc"]
    if point is not None:
        dic.resume({k: v for k, v in point.extra.items() if k.startswith("dic_")},
                   point.records["dic.nc"])
        for name in ("strain.nc", "compaction.nc"):
            if name in stage.writers:
                stage.writers[name].resume(point.records[name])
    return stage
