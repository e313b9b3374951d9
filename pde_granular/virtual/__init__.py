"""Virtual experiments: a forward model whose frames come with known ground truth."""

from .experiment import VirtualExperiment, load_virtual_experiment, run_virtual_experiment
from .fingers import growing_finger_masks
from .speckle import SpecklePattern, render_speckles, speckle_pattern

__all__ = [
    "SpecklePattern",
    "VirtualExperiment",
    "growing_finger_masks",
    "load_virtual_experiment",
    "render_speckles",
    "run_virtual_experiment",
    "speckle_pattern",
]
