"""The variables of every NetCDF file the package writes: one place for names, dims,
units, long names and storage types.

Grid files (``results.nc``, the truth's grid fields) are on ``time, x, y`` like
py-pde data; DIC files (``dic.nc``, ``strain.nc``, ``compaction.nc``) on ``time,
y_subset, x_subset`` (subset centres in m, named apart from the grid's ``x``, ``y``);
image fields of the truth on ``time, row, col``. Writers take their :class:`VariableSpec` from here, so a
file's description (README, docstrings) and its contents cannot drift apart.
"""

from __future__ import annotations

import numpy as np

from .netcdf import VariableSpec

__all__ = [
    "COMPACTION_VARIABLES",
    "DERIVED_VARIABLES",
    "DIC_FILE_VARIABLES",
    "DIC_VARIABLES",
    "INTERVAL",
    "PRESSURE_VARIABLES",
    "PROFILE_VARIABLES",
    "STRAIN_FIGURE_VARIABLES",
    "SUBSET_COORDS",
    "SUBSET_X",
    "SUBSET_Y",
    "STRAIN_INCREMENT_VARIABLES",
    "STRAIN_RATE_VARIABLES",
    "STRAIN_TOTAL_VARIABLES",
    "STRAIN_VARIABLES",
    "TRUTH_IMAGE_DISPLACEMENTS",
    "TRUTH_GRID_DISPLACEMENTS",
    "TRUTH_SPARSE_FIELDS",
    "TRUTH_VARIABLES",
    "PRESSURE_ROUNDING",
    "digits_for",
    "file_variables",
    "select",
    "subset_coords",
    "subset_dims",
    "truth_file_schema",
    "with_digits",
]

#: coordinates of the DIC subset centres [m], distinct from the grid's ``x``, ``y`` so
#: that a DIC file merged with a grid file keeps two grids instead of building the NaN
#: union of both
SUBSET_X = "x_subset"
SUBSET_Y = "y_subset"
#: ``name -> (units, long_name)`` of the subset coordinates in the files
SUBSET_COORDS = {
    SUBSET_Y: ("m", "subset centre across the flow (y of the DIC point)"),
    SUBSET_X: ("m", "subset centre along the flow (x of the DIC point, from the inlet)"),
}

_GRID = ("time", "x", "y")
_DIC = ("time", SUBSET_Y, SUBSET_X)
_IMAGE = ("time", "row", "col")
#: the image pixels a run's DIC samples (its subset centres), see truth_file_schema
_IMAGE_SAMPLED = ("time", "row_sample", "col_sample")
# flag values of the variable's own type (CF §3.5)
_CHANNEL_FLAG = {"flag_values": np.array([0, 1], np.int8), "flag_meanings": "packing channel"}


def _f4(dims, units, long_name, digits):
    """A float32 variable rounded to ``digits`` decimals after the point before compression."""
    return VariableSpec(dims, units, long_name, "f4", {}, digits)


def subset_dims(ds) -> tuple[str, str]:
    """Names ``(y, x)`` of the subset coordinates of a DIC dataset.

    ``(y_subset, x_subset)`` for the files and SI results of this package; ``(y,
    x)`` for a dataset on the plain names (the pixel results of
    :func:`trackers.dic.correlate`, or data a user built).
    """
    if SUBSET_X in ds.dims or SUBSET_X in getattr(ds, "coords", {}):
        return SUBSET_Y, SUBSET_X
    return "y", "x"


def subset_coords(y, x) -> dict[str, tuple[np.ndarray, str, str]]:
    """``FrameWriter`` coordinates of a DIC file: subset centres ``y``, ``x`` [m]."""
    return {SUBSET_Y: (np.asarray(y), *SUBSET_COORDS[SUBSET_Y]),
            SUBSET_X: (np.asarray(x), *SUBSET_COORDS[SUBSET_X])}


def digits_for(max_error: float) -> int:
    """The ``least_significant_digit`` whose rounding stays within ``max_error``.

    netCDF4 rounds to a power of two no larger than ``10**-digits``, so the stored
    value is within ``0.5 · 10**-digits ≤ max_error`` of the computed one.

    Parameters
    ----------
    max_error : float
        Largest rounding error allowed, in the variable's units (> 0).
    """
    if not (np.isfinite(max_error) and max_error > 0):
        raise ValueError(f"`max_error` must be a positive number, got {max_error!r}")
    return int(np.ceil(-np.log10(2.0 * max_error)))


def with_digits(spec: VariableSpec, digits: int | None, dtype: str | None = None) -> VariableSpec:
    """``spec`` stored with another rounding (and storage type)."""
    return VariableSpec(spec.dims, spec.units, spec.long_name, dtype or spec.dtype,
                        spec.attrs, digits)


#: pressures are rounded relative to the injection pressure: within 2.5e-5 p_in (at
#: 200 kPa the digits are -1, i.e. steps of 8 Pa and at most 4 Pa off), far below the
#: analysis's error (~1e-2 p_in) and its solver tolerance (1e-3 p_in)
PRESSURE_ROUNDING = 2.5e-5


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

#: the per-record variable of ``dic.nc`` and ``strain.nc`` that the velocities and
#: strain rates are derived from: the time between the two correlated frames
INTERVAL = "interval"
_INTERVAL_SPEC = VariableSpec(("time",), "s", "time between the two correlated frames "
                              "(the pair's reference frame and this one)")

#: ``dic.nc`` (:class:`trackers.dic_tracker.DICSequence`): float32 on a quantum of
#: about the DIC's best error (~1e-3 px on DIC Challenge Sample 14). The increments
#: ``u``, ``v`` on 2**-24 m = 6e-8 m (max error 3e-8 m = 3e-5 px at 1 mm/px), fine
#: enough that the velocities derived from them on reading (``vx = u / interval``,
#: :data:`DERIVED_VARIABLES`) keep the 2**-14 m/s = 6e-5 m/s they had when stored
#: apart: the rheology fit sets its speed threshold from the median absolute
#: velocity at rest, which a quantum of 1e-3 m/s (an eighth of the noise) shifts by
#: 0.7 % in the fitted alpha. The totals on 2**-20 m = 9.5e-7 m (max error 4.8e-7 m =
#: 5e-4 px), correlation on 2**-10. These are the variables of one DIC result in
#: memory (:attr:`trackers.dic_tracker.DICSequence.last_result`); the file stores
#: :data:`DIC_FILE_VARIABLES`
DIC_VARIABLES = {
    "u": _f4(_DIC, "m", "incremental displacement along x since the previous frame", 7),
    "v": _f4(_DIC, "m", "incremental displacement along y since the previous frame", 7),
    "u_total": _f4(_DIC, "m", "total Lagrangian displacement along x since the first frame", 6),
    "v_total": _f4(_DIC, "m", "total Lagrangian displacement along y since the first frame", 6),
    # derived on reading; the digits are those of u / interval at 1 ms frames
    "vx": _f4(_DIC, "m s-1", "granular velocity along x (increment / frame interval)", 4),
    "vy": _f4(_DIC, "m s-1", "granular velocity along y (increment / frame interval)", 4),
    "correlation": _f4(_DIC, "1", "zero-normalised cross-correlation of the subset", 3),
    "converged": VariableSpec(_DIC, "1", "1 where the subset was correlated", "i1"),
}

#: variables a reader gets without the file storing them: ``name -> source``, the
#: value being ``source / interval`` (:func:`pde_granular.io.derived.add_derived`);
#: storing them would repeat their source at the same precision (3.7 and 6.1 MB of
#: the default run's strain and DIC files)
DERIVED_VARIABLES = {
    "vx": "u",
    "vy": "v",
    "volumetric_rate": "volumetric_increment",
    "shear_rate": "gamma_xy_increment",
}

#: what ``dic.nc`` stores: :data:`DIC_VARIABLES` without the derived velocities, with
#: the interval of each record
DIC_FILE_VARIABLES = {**{name: spec for name, spec in DIC_VARIABLES.items()
                         if name not in DERIVED_VARIABLES},
                      INTERVAL: _INTERVAL_SPEC}


def file_variables(specs: dict[str, VariableSpec]) -> dict[str, VariableSpec]:
    """The variables a file stores for readers to see ``specs``: the derived ones
    (:data:`DERIVED_VARIABLES`) replaced by their sources and the record interval."""
    out: dict[str, VariableSpec] = {}
    derived = False
    for name, spec in specs.items():
        if name in DERIVED_VARIABLES:
            derived = True
            source = DERIVED_VARIABLES[name]
            if source not in out:
                out[source] = {**DIC_VARIABLES, **STRAIN_VARIABLES}[source]
        else:
            out[name] = spec
    if derived:
        out[INTERVAL] = _INTERVAL_SPEC
    return out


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
#: strain maps (Figs. EF, J), float32 on 2**-14 = 6.1e-5 (max error 3.1e-5; the DIC's
#: strain noise is 8e-4 at rest in the default run, so the rounding adds 0.05 % to
#: its variance) ...
STRAIN_INCREMENT_VARIABLES = {
    f"{name}_increment": _f4(
        _DIC, "1", f"{long_name} of the frame-to-frame displacement (increment)", 4)
    for name, long_name in _STRAINS.items()
}
#: ... the strains of the total displacement since the first frame, on the same
#: quantum (their noise is larger, 1e-3 at rest) ...
STRAIN_TOTAL_VARIABLES = {
    f"{name}_total": _f4(
        _DIC, "1", f"{long_name} of the total displacement since the first frame", 4)
    for name, long_name in _STRAINS.items()
}
#: ... both together ...
STRAIN_VARIABLES = {**STRAIN_INCREMENT_VARIABLES, **STRAIN_TOTAL_VARIABLES}
#: ... and the strain rates of the latest increment (increment / frame interval),
#: derived on reading from the stored increments (:data:`DERIVED_VARIABLES`): at 1 ms
#: frames on 2**-14 / 1e-3 = 0.061 s-1 (max error 0.031 s-1, the digits below; noise
#: 0.8 s-1 at rest)
STRAIN_RATE_VARIABLES = {
    "volumetric_rate": _f4(_DIC, "s-1", "volumetric strain rate of the latest increment", 1),
    "shear_rate": _f4(_DIC, "s-1", "shear strain rate of the latest increment", 1),
}
#: the strain variables a run stores by default (``[analyses] strain_variables =
#: "figures"``): those the paper's strain figures draw (Figs. EF and J); the others
#: follow from ``dic.nc`` with :func:`trackers.strain.green_lagrange_strain`
STRAIN_FIGURE_VARIABLES = ("volumetric_rate", "shear_rate", "volumetric_increment",
                           "gamma_xy_increment")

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
    # the grid fields of the truth: float32 rounded far below the errors they are
    # compared with (README, "Stored files"): the pressure within PRESSURE_ROUNDING
    # p_in (truth_file_schema sets its digits from p_in),
    # velocities on 2**-10 m/s (the DIC's velocity noise is 8e-3 m/s at 1 mm/px),
    # the divergence on 2**-4 s-1 (the paper's peak is 2.5 s-1, the DIC's volumetric
    # rate noise 0.8 s-1), displacements on 2**-17 m = 7.6e-6 m (the front is where
    # they pass pixel_size / 10 = 1e-4 m), the solid fraction on 2**-14
    "pressure": _f4(_GRID, "Pa", "pore overpressure above P0, channel at p_in, on "
                    "the forward grid (finer than the analysis grid)", -1),
    "velocity_x": _f4(_GRID, "m s-1", "bead velocity along x during the frame", 3),
    "velocity_y": _f4(_GRID, "m s-1", "bead velocity along y during the frame", 3),
    "velocity_divergence": _f4(_GRID, "s-1", "divergence of the bead velocity "
                               "(finite volume) during the frame", 1),
    "total_displacement_x": _f4(_GRID, "m", _LAGRANGIAN.format("x", "cell centre"), 5),
    "total_displacement_y": _f4(_GRID, "m", _LAGRANGIAN.format("y", "cell centre"), 5),
    "solid_fraction": _f4(_GRID, "1", "solid (bead) area fraction", 4),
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
    # the rendered tracer positions on 2**-10 px (the renderer's input; no check reads them)
    "tracer_displacement_x": _f4(_TRACER, "px", "total Lagrangian x displacement of the tracer", 3),
    "tracer_displacement_y": _f4(_TRACER, "px", "total Lagrangian y displacement of the tracer", 3),
    "channel_mask_image": VariableSpec(_IMAGE, "1", "channel pixels of the frame", "i1", _CHANNEL_FLAG),
    # image-resolution truth only where a check needs it: the mask at every pixel and
    # frame (segmentation IoU); the increments every frame (the DIC check) on 2**-14 px
    # = 6e-5 px, far below the DIC error they are compared with, and with the run's
    # DIC at its subset centres only (truth_file_schema); the totals at every pixel on
    # 2**-7 px = 7.8e-3 px (max error 3.9e-3 px: no check reads them, and the DIC's
    # totals they would be set against drift by 1e-2 px and more)
    "displacement_x_image": _f4(_IMAGE, "px", _INCREMENT.format("x (u)"), 4),
    "displacement_y_image": _f4(_IMAGE, "px", _INCREMENT.format("y (v)"), 4),
    "total_displacement_x_image": _f4(_IMAGE, "px", _LAGRANGIAN.format("x", "pixel centre"), 2),
    "total_displacement_y_image": _f4(_IMAGE, "px", _LAGRANGIAN.format("y", "pixel centre"), 2),
}

#: the fields of the truth that no check reads frame by frame
TRUTH_SPARSE_FIELDS = ("velocity_x", "velocity_y", "velocity_divergence",
                       "total_displacement_x_image", "total_displacement_y_image",
                       "tracer_displacement_x", "tracer_displacement_y")
#: the grid's total displacements, which the compaction-front check reads (at the
#: frames where they are stored)
TRUTH_GRID_DISPLACEMENTS = ("total_displacement_x", "total_displacement_y")
#: the image-resolution increments of the truth, which the DIC check reads
TRUTH_IMAGE_DISPLACEMENTS = ("displacement_x_image", "displacement_y_image")


def truth_file_schema(p_in: float, *, sampled: bool = False, every: int = 1,
                      displacement_every: int = 1) -> dict[str, VariableSpec]:
    """The variables of ``virtual/truth.nc`` for a run at ``p_in`` [Pa].

    The pressure is rounded within :data:`PRESSURE_ROUNDING` ``· p_in``. With
    ``sampled`` the :data:`TRUTH_IMAGE_DISPLACEMENTS` are on dims ``time,
    row_sample, col_sample`` (coordinates: the pixel rows and columns of the DIC's
    subset centres; a reader selects pixels by label, ``.sel(row_sample=rows,
    col_sample=cols)``, as it would ``.sel(row=rows, col=cols)`` on a complete
    image). With ``every > 1`` the :data:`TRUTH_SPARSE_FIELDS` hold every n-th
    frame and the last one, fill values (NaN) in the other records (``comment``
    attributes say so); ``displacement_every`` does the same for the grid's
    :data:`TRUTH_GRID_DISPLACEMENTS`.
    """
    specs = dict(TRUTH_VARIABLES)
    specs["pressure"] = with_digits(specs["pressure"], digits_for(PRESSURE_ROUNDING * p_in))

    def commented(name: str, comment: str) -> None:
        s = specs[name]
        specs[name] = VariableSpec(s.dims, s.units, s.long_name, s.dtype,
                                   {**s.attrs, "comment": comment}, s.least_significant_digit)

    if sampled:
        for name in TRUTH_IMAGE_DISPLACEMENTS:
            s = specs[name]
            specs[name] = VariableSpec(_IMAGE_SAMPLED, s.units, s.long_name, s.dtype,
                                       {**s.attrs, "comment": "at the pixels the run's DIC "
                                        "samples (its subset centres) only"},
                                       s.least_significant_digit)
    for names, n in ((TRUTH_SPARSE_FIELDS, every), (TRUTH_GRID_DISPLACEMENTS, displacement_every)):
        if n > 1:
            for name in names:
                commented(name, f"stored at the frames k with k % {n} == 0 and at the "
                                "last frame; NaN in the other records")
    return specs
