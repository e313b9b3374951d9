"""py-pde PDE classes of the pore pressure."""

from .pore_pressure import PorePressurePDE

__all__ = ["PorePressurePDE"]
