"""Virtual experiments: a forward model whose frames come with known ground truth."""

from .compare import compare_with_truth, intersection_over_union
from .experiment import VirtualExperiment, load_virtual_experiment, run_virtual_experiment
from .fingers import growing_finger_masks
from .speckle import SpecklePattern, render_speckles, speckle_pattern

__all__ = [
    "SpecklePattern",
    "VirtualExperiment",
    "compare_with_truth",
    "growing_finger_masks",
    "intersection_over_union",
    "load_virtual_experiment",
    "render_speckles",
    "run_virtual_experiment",
    "speckle_pattern",
]
