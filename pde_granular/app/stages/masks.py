"""Stage 2, the channel masks: made once, on the image and on the grid.

The image masks ([frame, row, col], True = channel) give the DIC its region of
interest; the grid masks ([frame, x, y]) are what the PDE holds at p_in. Both come
from one segmentation of the film, so the two can never disagree.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...geometry import HeleShawCell
from ..scenes import Scene
from .film import Film

__all__ = ["ChannelMasks", "channel_masks", "read_mask_folder"]


@dataclass
class ChannelMasks:
    """The channel of every frame: ``grid`` [frame, x, y]; ``image`` [frame, row, col]
    when the masks came from camera frames (None for synthetic and mask-file sources)."""

    grid: np.ndarray | None
    image: np.ndarray | None = None
    seconds: float = 0.0
    #: where the image puts the channel edge between grid cell centres, per frame
    #: ([frame, 4, x, y], eq:channeledge); None: on the channel cells' faces
    edges: np.ndarray | None = None

    def material_region(self, k: int) -> np.ndarray:
        """Where frame ``k`` shows beads, not channel: the DIC's region of interest."""
        return ~self.image[k]


def read_mask_folder(folder: Path, n_frames: int) -> list[np.ndarray]:
    """The first ``n_frames`` mask images of a folder, as booleans (nonzero = channel)."""
    from trackers.frames import FrameSource

    source = FrameSource(folder)
    if len(source) < n_frames:
        raise ValueError(f"the masks folder {folder} holds {len(source)} masks but the scene "
                         f"asks for {n_frames} frames")
    return [source[k] > 0 for k in range(n_frames)]


def _segment_film(film: Film, n_frames: int, threshold: float) -> np.ndarray:
    """The paper's 30 % rule on the whole film, using what a film tells: the channel
    only grows, one frame's noise is outvoted, the channel reaches the inlet."""
    from trackers.segmentation import segment_channels

    return segment_channels(film.frames, threshold, n_frames=n_frames)


def channel_masks(scene: Scene, cell: HeleShawCell, film: Film, *, grid: bool = True) -> ChannelMasks:
    """The channel masks of a scene's frames; ``grid=False`` skips the grid masks
    (a DIC-only run needs the image masks alone)."""
    t0 = time.perf_counter()
    n_frames, source = scene.time.n_frames, scene.frames.source
    image = None
    if source == "synthetic":
        from ...virtual.fingers import growing_finger_masks

        on_grid = growing_finger_masks(cell.shape, n_frames, advance=scene.frames.advance,
                                       seed=scene.frames.seed)
    elif source == "masks":
        from trackers.channel_mask import masks_on_grid

        on_grid = masks_on_grid(read_mask_folder(Path(scene.frames.path), n_frames), cell,
                                source="mask_images")
    else:
        image = _segment_film(film, n_frames, scene.frames.threshold)
        on_grid = np.stack([cell.mask_from_image(m) for m in image]) if grid else None
        if grid:
            from ...operators import channel_edge_fractions

            edges = np.stack([channel_edge_fractions(cell, g, m) for g, m in zip(on_grid, image)])
            return ChannelMasks(on_grid, image, time.perf_counter() - t0, edges)
    return ChannelMasks(on_grid, image, time.perf_counter() - t0)
