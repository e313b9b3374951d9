"""Analyses of stored or live pressure fields (profiles, depths, gradients)."""

from .profiles import (
    characteristic_depth,
    depth_analysis,
    gradient_magnitude,
    pressure_gradient,
    rigid_reference_depths,
    width_averaged_profile,
)

__all__ = [
    "characteristic_depth",
    "depth_analysis",
    "gradient_magnitude",
    "pressure_gradient",
    "rigid_reference_depths",
    "width_averaged_profile",
]
