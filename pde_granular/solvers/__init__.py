"""Time integrators for the pore-pressure equation, registered with py-pde by name.

Importing this package registers ``solver="exponential"`` (:class:`ExponentialSolver`).
"""

from .chebyshev import chebyshev_coefficients, degree_for_tolerance, truncation_tails
from .exponential import ExponentialSolver

__all__ = [
    "ExponentialSolver",
    "chebyshev_coefficients",
    "degree_for_tolerance",
    "truncation_tails",
]
