"""Subset-based digital image correlation (ZNSSD, IC-GN, B-spline interpolation)."""

from .bspline import SplineImage
from .engine import correlate, subset_grid, subset_template

__all__ = ["SplineImage", "correlate", "subset_grid", "subset_template"]
