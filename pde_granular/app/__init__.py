"""The application layer: scenes, the main job, figures, the command line, Dask jobs.

This is the only part of the project that imports both the core (``pde_granular``)
and the tracker plugins (``trackers``); neither of those imports it.
"""

from .client import get_client
from .distributed import correlate_sequence
from .pipeline import RunResult, plan_components, run_scene
from .results import open_results
from .scenes import Scene, SceneError, default_scene_path, load_scene
from .sweep import SweepRun, sweep

__all__ = [
    "RunResult",
    "Scene",
    "SceneError",
    "correlate_sequence",
    "default_scene_path",
    "get_client",
    "load_scene",
    "open_results",
    "plan_components",
    "run_scene",
    "sweep",
    "SweepRun",
]
