"""Stage 1, the film: a virtual experiment rendered, or a recording opened."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ...geometry import HeleShawCell
from ..scenes import Scene

__all__ = ["Film", "open_film", "TRUTH_FIELDS_EVERY"]

#: the truth's velocity, divergence, total displacement images and
#: tracer positions are kept every n-th frame (20 ms at 1 ms frames) and at the last:
#: no check reads them frame by frame (unless the pressure takes the true velocity)
TRUTH_FIELDS_EVERY = 20


@dataclass
class Film:
    """The camera frames of a run, where they are, and the forward run behind them."""

    frames: Any | None = None          # trackers.FrameSource, None without images
    path: Path | None = None
    experiment: Any | None = None      # pde_granular.virtual.VirtualExperiment
    seconds: float = 0.0               # spent rendering the virtual experiment
    note: str | None = None            # a mismatch worth reporting in the summary
    #: the packing's window in the recorded frames (trackers.PackingRegion); None
    #: when the frames are the packing (a virtual film, or frames cropped to it)
    region: Any | None = None


def _virtual_experiment(scene: Scene, cell: HeleShawCell, output: Path, *, reuse: bool,
                        progress: bool):
    from ...virtual.experiment import load_virtual_experiment, run_virtual_experiment

    if reuse:
        # the scene equals the stored one, so a finished forward run is this one
        try:
            return load_virtual_experiment(output / "virtual",
                                           keep_fields=_takes_true_velocity(scene))
        except (OSError, ValueError, KeyError):
            pass
    v, tm = scene.virtual, scene.time
    return run_virtual_experiment(
        output / "virtual", p_in=scene.injection.p_in, n_frames=tm.n_frames,
        length=cell.length, width=cell.width, spacing=cell.spacings[0],
        pixel_size=cell.pixel_size, frame_interval=tm.frame_interval, gap=cell.gap,
        tracer_fraction=v.tracer_fraction, camera=v.make_camera(), seed=v.seed,
        progress=progress, **_truth_sampling(scene, cell), **v.model(),
        # the stages read the truth from truth.nc; only a pressure driven by the true
        # velocity takes a field from memory (7.2 GB of fields at paper scale)
        keep_fields=_takes_true_velocity(scene))


def _takes_true_velocity(scene: Scene) -> bool:
    """Whether the pressure stage takes the forward model's velocity, the one stage
    that reads the truth from memory rather than from ``truth.nc``."""
    return scene.material.velocity == "truth"


def _truth_sampling(scene: Scene, cell: HeleShawCell) -> dict[str, Any]:
    """Where the truth keeps its image displacements and its per-frame grid fields:
    at the run's DIC subset centres (the DIC check reads nothing else), every frame
    of the velocity only when the pressure stage takes it from the truth, and the
    grid's total displacements at the frames the run stores its pressure."""
    a = scene.analyses
    out: dict[str, Any] = {"truth_fields_every":
                           1 if _takes_true_velocity(scene) else TRUTH_FIELDS_EVERY,
                           # the compaction-front check at the frames the run stores
                           "truth_displacement_every": a.store_every}
    if a.wants_dic():
        from trackers.dic.engine import subset_grid

        cols, rows = subset_grid(cell.image_shape(), a.subset_radius, a.subset_step)
        out["truth_points"] = (rows, cols)
    return out


def _read_packing_window(film: Film) -> None:
    """Frames larger than the packing are read through its window, found in frame 0:
    the grid's x = 0 then lies on the inlet line and the DIC sees only the packing."""
    from trackers.calibration import packing_region
    from trackers.frames import FrameSource

    region = packing_region(film.frames.raw(0))
    if region.is_whole(film.frames.shape):
        return
    film.region = region
    film.frames = FrameSource(film.path, region=region)
    film.note = (f"the packing fills rows {region.row_start}-{region.row_stop - 1} and columns "
                 f"{region.col_start}-{region.col_stop - 1} of the {film.frames.stored_shape} px "
                 f"frames (inlet line at column {region.inlet_col}); the analysis reads that "
                 "window")


def open_film(scene: Scene, cell: HeleShawCell, output: Path, *, reuse: bool = False,
              progress: bool = True) -> Film:
    """The film of a scene: rendered (``virtual``), opened (``images``) or none.

    ``reuse`` reopens a finished virtual experiment in ``output/virtual`` instead of
    rendering it again (a resumed run).
    """
    film = Film()
    if scene.frames.source == "virtual":
        t0 = time.perf_counter()
        film.experiment = _virtual_experiment(scene, cell, output, reuse=reuse, progress=progress)
        film.seconds = time.perf_counter() - t0
        film.path = film.experiment.frames_dir
    elif scene.frames.source == "images":
        film.path = Path(scene.frames.path)
    else:
        return film
    from trackers.frames import FrameSource

    film.frames = FrameSource(film.path)
    if film.experiment is None:
        _read_packing_window(film)
    n_frames = scene.time.n_frames
    if len(film.frames) < n_frames:
        raise ValueError(f"the film at {film.path} has {len(film.frames)} frames but the scene "
                         f"asks for {n_frames}")
    expected = cell.image_shape()
    if film.frames.shape != expected and film.experiment is None:
        # the scene check held the pixel size along x to the image; what is left is
        # the aspect ratio (e.g. a cell width that differs a little from the drawing)
        film.note = ((film.note + "; ") if film.note else "") + (
            f"the packing is {film.frames.shape} px; the cell at pixel_size "
            f"{cell.pixel_size:.4g} m/px spans {expected} px")
    if film.frames.frame_interval is not None:
        film.note = ((film.note + "; ") if film.note else "") + (
            f"the recording's frame interval is {film.frames.frame_interval:.6g} s, the run "
            f"uses {scene.time.frame_interval:.6g} s")
    return film
