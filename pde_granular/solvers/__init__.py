"""Time integrators for the pore-pressure equation, registered with py-pde by name.

Importing this package registers ``solver="exponential"`` (:class:`ExponentialSolver`).
"""

from .chebyshev import (
    accumulation_bounds,
    chebyshev_coefficients,
    degree_for_tolerance,
    truncation_tails,
)
from .exponential import ExponentialSolver

__all__ = [
    "ExponentialSolver",
    "accumulation_bounds",
    "chebyshev_coefficients",
    "degree_for_tolerance",
    "truncation_tails",
]
