"""The variables of every NetCDF file the package writes: one place for names, dims,
units, long names and storage types.

Grid files (``results.nc``, the truth's grid fields) are on ``time, x, y`` like
py-pde data; DIC files on ``time, y, x`` (subset centres in m); image fields of the
truth on ``time, row, col``. Writers take their :class:`VariableSpec` from here, so a
file's description (README, docstrings) and its contents cannot drift apart.
"""

from __future__ import annotations

import numpy as np

from .netcdf import VariableSpec

__all__ = [
    "COMPACTION_VARIABLES",
    "DIC_VARIABLES",
    "PRESSURE_VARIABLES",
    "PROFILE_VARIABLES",
    "STRAIN_INCREMENT_VARIABLES",
    "STRAIN_RATE_VARIABLES",
    "STRAIN_TOTAL_VARIABLES",
    "STRAIN_VARIABLES",
    "TRUTH_VARIABLES",
    "select",
]

_GRID = ("time", "x", "y")
_DIC = ("time", "y", "x")
_IMAGE = ("time", "row", "col")
# flag values of the variable's own type (CF §3.5)
_CHANNEL_FLAG = {"flag_values": np.array([0, 1], np.int8), "flag_meanings": "packing channel"}


def _f4(dims, units, long_name, digits):
    """A float32 variable rounded to ``digits`` decimals after the point before compression."""
    return VariableSpec(dims, units, long_name, "f4", {}, digits)


def select(specs: dict[str, VariableSpec], names, what: str = "variables") -> dict[str, VariableSpec]:
    """The specs of ``names`` in that order; an unknown name is an error listing the known."""
    unknown = set(names) - set(specs)
    if unknown:
        raise ValueError(f"unknown {what} {sorted(unknown)}; choose from {sorted(specs)}")
    return {name: specs[name] for name in names}


#: ``results.nc`` (:class:`trackers.storage.PressureStorageTracker`)
PRESSURE_VARIABLES = {
    "pressure": VariableSpec(_GRID, "Pa", "pore overpressure above P0"),
    "channel_mask": VariableSpec(_GRID, "1", "air channel held at injection pressure", "i1",
                                 _CHANNEL_FLAG),
    "porosity": VariableSpec(("time",), "1", "porosity of the packing"),
    "diffusivity": VariableSpec(("time",), "m2 s-1", "pore-pressure diffusivity"),
    "laplace_pressure": VariableSpec(_GRID, "Pa", "steady (Laplace) pressure for the same channel"),
}

#: ``analysis.nc``: width-averaged profiles and characteristic depths
PROFILE_VARIABLES = {
    "pressure_profile": VariableSpec(("time", "x"), "Pa", "width-averaged diffusing pressure P_x"),
    "depth_diffusing": VariableSpec(("time",), "m", "characteristic depth s_D (P_x = p_in/e)"),
    "laplace_profile": VariableSpec(("time", "x"), "Pa", "width-averaged Laplace pressure P_x"),
    "depth_laplace": VariableSpec(("time",), "m", "characteristic depth s_L (P_x = p_in/e)"),
    "depth_difference": VariableSpec(("time",), "m", "s_L - s_D"),
}

#: ``dic.nc`` (:class:`trackers.dic_tracker.DICSequence`): float32 rounded far below the
#: DIC's own error (~1e-3 px): displacements to 5e-8 m (7e-5 px at 0.7 mm/px),
#: velocities to 5e-5 m/s, correlation to 5e-5
DIC_VARIABLES = {
    "u": _f4(_DIC, "m", "incremental displacement along x since the previous frame", 7),
    "v": _f4(_DIC, "m", "incremental displacement along y since the previous frame", 7),
    "u_total": _f4(_DIC, "m", "total Lagrangian displacement along x since the first frame", 7),
    "v_total": _f4(_DIC, "m", "total Lagrangian displacement along y since the first frame", 7),
    "vx": _f4(_DIC, "m s-1", "granular velocity along x (increment / frame interval)", 4),
    "vy": _f4(_DIC, "m s-1", "granular velocity along y (increment / frame interval)", 4),
    "correlation": _f4(_DIC, "1", "zero-normalised cross-correlation of the subset", 4),
    "converged": VariableSpec(_DIC, "1", "1 where the subset was correlated", "i1"),
}

#: the strains of eq:strain that ``strain.nc`` stores, each of the incremental and of
#: the total displacement (names of :func:`trackers.strain.green_lagrange_strain`)
_STRAINS = {
    "exx": "Green-Lagrange strain E_xx",
    "eyy": "Green-Lagrange strain E_yy",
    "exy": "Green-Lagrange strain E_xy",
    "epsilon_xx": "small strain epsilon_xx",
    "epsilon_yy": "small strain epsilon_yy",
    "gamma_xy": "small shear strain (du/dy + dv/dx)/2",
    "volumetric": "volumetric strain epsilon_xx + epsilon_yy",
}
#: ``strain.nc``: strains of the latest frame-to-frame (1 ms) increment, the paper's
#: strain maps (Figs. EF, J), float32 to 5e-8 (the DIC's strain noise is ~1e-4) ...
STRAIN_INCREMENT_VARIABLES = {
    f"{name}_increment": _f4(
        _DIC, "1", f"{long_name} of the frame-to-frame displacement (increment)", 7)
    for name, long_name in _STRAINS.items()
}
#: ... the strains of the total displacement since the first frame, to 5e-7 ...
STRAIN_TOTAL_VARIABLES = {
    f"{name}_total": _f4(
        _DIC, "1", f"{long_name} of the total displacement since the first frame", 6)
    for name, long_name in _STRAINS.items()
}
#: ... both together ...
STRAIN_VARIABLES = {**STRAIN_INCREMENT_VARIABLES, **STRAIN_TOTAL_VARIABLES}
#: ... and the strain rates of the latest increment (increment / frame interval), to
#: 5e-4 s-1 (noise ~0.1 s-1)
STRAIN_RATE_VARIABLES = {
    "volumetric_rate": _f4(_DIC, "s-1", "volumetric strain rate of the latest increment", 3),
    "shear_rate": _f4(_DIC, "s-1", "shear strain rate of the latest increment", 3),
}

#: ``compaction.nc`` (:class:`trackers.analysis_trackers.CompactionTracker`)
COMPACTION_VARIABLES = {
    "front_depth": VariableSpec(("time",), "m", "depth of the compaction front"),
    "zone_area": VariableSpec(("time",), "m2", "area of the compacted zone"),
    "front_speed": VariableSpec(("time",), "m s-1", "speed of the compaction front"),
    "outlet_edge": VariableSpec(("time",), "m", "outlet as the DIC sees it (last column with data)"),
    "compacted_zone": VariableSpec(_DIC, "1", "compacted zone (1 = inside)", "i1",
                                   {"flag_values": np.array([0, 1], np.int8),
                                    "flag_meanings": "outside inside"}),
}

_LAGRANGIAN = "total Lagrangian {} displacement of the material that started at the {}"
_INCREMENT = ("frame-to-frame {} displacement of the material at the pixel centre in "
              "the previous frame")
_TRACER = ("time", "tracer")

#: ``virtual/truth.nc`` (:func:`pde_granular.virtual.run_virtual_experiment`)
TRUTH_VARIABLES = {
    "channel_mask": VariableSpec(_GRID, "1", "channel (bead-free) cells on the grid", "i1",
                                 _CHANNEL_FLAG),
    # the grid fields of the truth: float32 rounded far below the errors they measure
    # (the analysis's pressure error is ~1e-2 p_in, its DIC error ~1e-2 px)
    "pressure": _f4(_GRID, "Pa", "pore overpressure above P0, channel at p_in, on "
                    "the forward grid (finer than the analysis grid)", 1),
    "velocity_x": _f4(_GRID, "m s-1", "bead velocity along x during the frame", 5),
    "velocity_y": _f4(_GRID, "m s-1", "bead velocity along y during the frame", 5),
    "velocity_divergence": _f4(_GRID, "s-1", "divergence of the bead velocity "
                               "(finite volume) during the frame", 4),
    "total_displacement_x": _f4(_GRID, "m", _LAGRANGIAN.format("x", "cell centre"), 8),
    "total_displacement_y": _f4(_GRID, "m", _LAGRANGIAN.format("y", "cell centre"), 8),
    "solid_fraction": _f4(_GRID, "1", "solid (bead) area fraction", 6),
    "mobility": VariableSpec(("time",), "m2 Pa-1 s-1", "prescribed Bingham mobility h^2/mu_B of the frame"),
    "bingham_viscosity": VariableSpec(("time",), "Pa s", "Bingham viscosity mu_B = h^2/mobility"),
    "channel_area": VariableSpec(("time",), "m2", "channel area A_c"),
    "porosity": VariableSpec(("time",), "1", "porosity of the packing (eq:porosity)"),
    "diffusivity": VariableSpec(("time",), "m2 s-1", "pore-pressure diffusivity (eq:diffconst)"),
    "threshold_gradient": VariableSpec(("x", "y"), "Pa m-1", "Bingham displacement threshold grad P_c "
                                       "of the interface (channel growth, appendix A3)"),
    "flow_threshold_gradient": VariableSpec(("x", "y"), "Pa m-1", "Bingham threshold grad P_c of "
                                            "the bulk bead flow"),
    "tracer_col": VariableSpec(("tracer",), "px", "column of the tracer bead centre in frame 0"),
    "tracer_row": VariableSpec(("tracer",), "px", "row of the tracer bead centre in frame 0"),
    "tracer_displacement_x": VariableSpec(_TRACER, "px", "total Lagrangian x displacement of the tracer"),
    "tracer_displacement_y": VariableSpec(_TRACER, "px", "total Lagrangian y displacement of the tracer"),
    "channel_mask_image": VariableSpec(_IMAGE, "1", "channel pixels of the frame", "i1", _CHANNEL_FLAG),
    # image-resolution truth only where a check needs it (segmentation IoU, DIC error),
    # rounded to 5e-5 px, far below the DIC error it is compared with
    "displacement_x_image": _f4(_IMAGE, "px", _INCREMENT.format("x (u)"), 4),
    "displacement_y_image": _f4(_IMAGE, "px", _INCREMENT.format("y (v)"), 4),
    "total_displacement_x_image": _f4(_IMAGE, "px", _LAGRANGIAN.format("x", "pixel centre"), 4),
    "total_displacement_y_image": _f4(_IMAGE, "px", _LAGRANGIAN.format("y", "pixel centre"), 4),
}
