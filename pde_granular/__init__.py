"""pde-granular: pore pressure and deformation of granular packings under air injection.

A py-pde plugin. See the README for a tour; the public API is listed in ``__all__``.
"""

from .analysis import (
    characteristic_depth,
    depth_analysis,
    gradient_magnitude,
    pressure_gradient,
    rigid_reference_depths,
    width_averaged_profile,
)
from .geometry import HeleShawCell
from .material import (
    characteristic_length,
    characteristic_time,
    diffusivity,
    permeability,
    porosity_from_channel_area,
)
from . import solvers  # noqa: F401 - registers the package's py-pde solvers by name
from .pdes import PorePressurePDE
from .references.analytic import analytic_pressure_1d
from .references.crank_nicolson import crank_nicolson_reference
from .references.steady import jacobi_relaxation, steady_pressure
from .solvers import ExponentialSolver
from .virtual import VirtualExperiment, run_virtual_experiment

__version__ = "0.1.0"

__all__ = [
    "ExponentialSolver",
    "HeleShawCell",
    "PorePressurePDE",
    "VirtualExperiment",
    "analytic_pressure_1d",
    "characteristic_depth",
    "characteristic_length",
    "crank_nicolson_reference",
    "characteristic_time",
    "depth_analysis",
    "diffusivity",
    "gradient_magnitude",
    "jacobi_relaxation",
    "permeability",
    "porosity_from_channel_area",
    "pressure_gradient",
    "rigid_reference_depths",
    "run_virtual_experiment",
    "steady_pressure",
    "width_averaged_profile",
]
