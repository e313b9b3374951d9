"""Material laws of the packing: Carman–Kozeny diffusivity and porosity evolution.

All quantities are SI. The defaults are the paper's: polystyrene beads of
``d = 80 µm``, air of viscosity ``μ = 1.81e-5 Pa s`` at ``P0 = 100 kPa``, initial
solid fraction ``ρ_s0 = 0.44``.
"""

from __future__ import annotations

import numpy as np

from .validation import check_open_unit_interval, check_positive

__all__ = [
    "GRAIN_DIAMETER",
    "AIR_VISCOSITY",
    "ATMOSPHERIC_PRESSURE",
    "INITIAL_SOLID_FRACTION",
    "permeability",
    "diffusivity",
    "porosity_from_channel_area",
    "characteristic_time",
    "characteristic_length",
]

GRAIN_DIAMETER = 80e-6  #: bead diameter d [m]
AIR_VISCOSITY = 1.81e-5  #: dynamic viscosity of air μ [Pa s]
ATMOSPHERIC_PRESSURE = 1e5  #: reference absolute pressure P0 [Pa]
INITIAL_SOLID_FRACTION = 0.44  #: ρ_s0, solid volume fraction of the initial packing


def permeability(porosity, grain_diameter: float = GRAIN_DIAMETER):
    """Carman–Kozeny permeability ``κ = d² φ³ / (180 (1 − φ)²)`` [m²].

    Parameters
    ----------
    porosity : float or array_like
        Porosity φ, strictly between 0 and 1.
    grain_diameter : float
        Bead diameter d [m].

    Examples
    --------
    >>> f"{permeability(0.56):.3e}"          # the paper's packing [m²]
    '3.225e-11'
    """
    phi = check_open_unit_interval("porosity", porosity)
    d = check_positive("grain_diameter", grain_diameter)
    return d**2 * np.power(phi, 3) / (180.0 * (1.0 - phi) ** 2)


def diffusivity(
    porosity,
    grain_diameter: float = GRAIN_DIAMETER,
    viscosity: float = AIR_VISCOSITY,
    p0: float = ATMOSPHERIC_PRESSURE,
):
    """Pore-pressure diffusivity ``D = κ P0 / (φ μ)`` [m²/s] (paper eq:diffconst).

    With Carman–Kozeny permeability this is ``D = d² φ² P0 / (180 (1 − φ)² μ)``.

    Parameters
    ----------
    porosity : float or array_like
        Porosity φ, strictly between 0 and 1.
    grain_diameter : float
        Bead diameter d [m].
    viscosity : float
        Dynamic viscosity of the pore fluid μ [Pa s].
    p0 : float
        Absolute reference pressure P0 [Pa]; ``1/P0`` is the ideal-gas compressibility.

    Returns
    -------
    float or numpy.ndarray
        Diffusivity in m²/s. ``diffusivity(0.56)`` ≈ 0.32 m²/s.

    Examples
    --------
    >>> round(float(diffusivity(0.56)), 3)   # the paper's packing [m²/s]
    0.318
    >>> diffusivity([0.5, 0.6]).round(3)     # arrays too; D grows with the porosity
    array([0.196, 0.442])
    """
    phi = check_open_unit_interval("porosity", porosity)
    mu = check_positive("viscosity", viscosity)
    p0 = check_positive("p0", p0)
    return permeability(phi, grain_diameter) * p0 / (phi * mu)


def porosity_from_channel_area(
    channel_area, initial_area, solid_fraction0: float = INITIAL_SOLID_FRACTION
):
    """Porosity of the packing after a channel of area ``A_c`` opened (eq:porosity).

    ``φ(t) = 1 − ρ_s0 A0 / (A0 − A_c(t))``: the beads that left the channel are
    spread uniformly over the remaining area.

    Parameters
    ----------
    channel_area : float or array_like
        Channel (bead-free) area A_c [m²], ``0 <= A_c < A0``.
    initial_area : float
        Area of the initial packing A0 [m²].
    solid_fraction0 : float
        Initial solid fraction ρ_s0.

    Returns
    -------
    float or numpy.ndarray
        Porosity φ. Raises ``ValueError`` if the channel is so large that the beads
        would have to be packed denser than space allows (φ ≤ 0).

    Examples
    --------
    >>> porosity_from_channel_area(0.0, 0.224)              # no channel yet: 1 − ρ_s0
    0.56
    >>> round(porosity_from_channel_area(0.02, 0.224), 4)   # 0.02 m² opened in the paper's cell
    0.5169
    """
    a0 = check_positive("initial_area", initial_area)
    rho0 = float(check_open_unit_interval("solid_fraction0", solid_fraction0))
    ac = np.asarray(channel_area, dtype=float)
    if not np.all(np.isfinite(ac)) or np.any(ac < 0) or np.any(ac >= a0):
        raise ValueError(
            f"`channel_area` must be finite and in [0, initial_area={a0}) m², got "
            f"values in [{ac.min()}, {ac.max()}]"
        )
    phi = 1.0 - rho0 * a0 / (a0 - ac)
    if np.any(phi <= 0):
        raise ValueError(
            "`channel_area` is too large: the displaced beads cannot fit in the rest "
            f"of the cell (porosity would be {np.min(phi):.3g} <= 0)"
        )
    return float(phi) if phi.ndim == 0 else phi


def characteristic_time(length: float, diffusivity: float) -> float:
    """Diffusive relaxation time ``τ = L² / (2 D)`` [s] (eq:chartime).

    Examples
    --------
    >>> round(characteristic_time(0.70, diffusivity(0.56)), 2)   # the paper's cell [s]
    0.77
    """
    length = check_positive("length", length)
    diffusivity = check_positive("diffusivity", diffusivity)
    return length**2 / (2.0 * diffusivity)


def characteristic_length(time, diffusivity: float):
    """Diffusion length ``sqrt(2 D t)`` [m] reached after time ``t`` (eq:charlen).

    Examples
    --------
    >>> round(characteristic_length(1e-3, diffusivity(0.56)) * 1e3, 1)   # [mm] after 1 ms
    25.2
    """
    diffusivity = check_positive("diffusivity", diffusivity)
    t = np.asarray(time, dtype=float)
    if np.any(t < 0):
        raise ValueError("`time` must be non-negative")
    out = np.sqrt(2.0 * diffusivity * t)
    return float(out) if out.ndim == 0 else out
