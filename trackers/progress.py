"""A progress bar in film frames for py-pde runs.

py-pde's own ``"progress"`` tracker counts simulated seconds (``0.119`` of
``0.11900000000000001`` at "524 s/it") and fires at wall-clock intervals, which adds
solver steps that depend on the machine's speed. This one fires at the frame times
the run stops at anyway, so it adds no step and shows frames per second.
"""

from __future__ import annotations

from typing import Any

from pde.trackers.base import InfoDict, TrackerBase

from pde_granular.validation import check_positive

from ._base import frame_index

__all__ = ["FrameProgressTracker"]


class FrameProgressTracker(TrackerBase):
    """A tqdm bar over the frames of a run.

    Parameters
    ----------
    n_frames : int
        Frames of the film (the bar ends at frame ``n_frames − 1``).
    frame_interval : float
        Time between frames [s].
    description : str
        Text before the bar.
    """

    def __init__(self, n_frames: int, frame_interval: float, description: str = "frames"):
        self.frame_interval = check_positive("frame_interval", frame_interval)
        super().__init__(interrupts=self.frame_interval)
        self.n_frames = int(n_frames)
        self.description = description
        self._bar: Any = None

    def initialize(self, field, info: InfoDict | None = None) -> float:
        from tqdm.auto import tqdm

        t_start = float((info or {}).get("controller", {}).get("t_start", 0.0))
        first = frame_index(t_start, self.frame_interval, atol=0.5 * self.frame_interval)
        self._bar = tqdm(total=self.n_frames - 1, initial=first, desc=self.description,
                         unit="frame", leave=True)
        return super().initialize(field, info)

    def handle(self, field, t: float) -> None:
        k = frame_index(t, self.frame_interval, atol=0.5 * self.frame_interval)
        if self._bar is not None and k > self._bar.n:
            self._bar.update(min(k, self.n_frames - 1) - self._bar.n)

    def finalize(self, info: InfoDict | None = None) -> None:
        if self._bar is not None:
            self._bar.close()
        super().finalize(info)
