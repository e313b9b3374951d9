"""Virtual experiments: synthetic images with known ground truth."""

from .speckle import SpecklePattern, render_speckles, speckle_pattern

__all__ = ["SpecklePattern", "render_speckles", "speckle_pattern"]
