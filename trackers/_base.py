"""Plumbing shared by the frame-synchronous trackers."""

from __future__ import annotations

import math
from typing import Any

__all__ = ["frame_index", "check_frame_interval_fits"]


def frame_index(t: float, frame_interval: float, *, atol: float | None = None) -> int:
    """Index k of the frame whose start time ``k * frame_interval`` is ``t``.

    Raises ``RuntimeError`` when ``t`` lies off the frame grid by more than ``atol``
    (default 1e-5 of a frame), which means the solver's steps drift against
    the frames.
    """
    k = round(t / frame_interval)
    tol = 1e-5 * frame_interval if atol is None else atol
    if abs(t - k * frame_interval) > tol:
        raise RuntimeError(
            f"tracker called at t = {t!r} s, which is not a frame time "
            f"(k * {frame_interval} s); choose a time step `dt` that divides the frame "
            "interval exactly"
        )
    return int(k)


def check_frame_interval_fits(frame_interval: float, info: dict[str, Any] | None) -> None:
    """Raise a clear error when a fixed solver step does not divide the frame interval.

    py-pde's fixed-step solvers round the number of steps between interrupts, so a
    step that does not divide the frame interval makes every frame slightly too short
    or too long.
    """
    solver = (info or {}).get("solver", {})
    dt = solver.get("dt")
    if dt is None or solver.get("dt_adaptive", False):
        return
    ratio = frame_interval / float(dt)
    if ratio < 1 - 1e-9 or abs(ratio - round(ratio)) > 1e-6 * max(ratio, 1.0):
        raise ValueError(
            f"the frame interval {frame_interval} s is not a whole multiple of the "
            f"solver time step dt = {dt} s (ratio {ratio:.6g}); pick dt = "
            f"{frame_interval} / n for a whole number n"
        )
    if not math.isfinite(ratio):
        raise ValueError("the solver time step must be finite")
