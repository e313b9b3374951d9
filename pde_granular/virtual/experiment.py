"""The whole virtual experiment: pressure, channel growth, bead motion and camera frames.

The forward model runs on its own grid, ``refinement`` times finer in each direction
than the analysis grid of the scene (default 2: 2.5 mm cells under a 5 mm analysis
grid), and shares no code with the analysis it checks. Every frame
(``frame_interval`` = 1 ms, as the paper's 1000 frames/s camera):

1. the pore pressure diffuses for one frame with the channel of the previous frame
   held at ``p_in`` (:mod:`~pde_granular.virtual.truth_pressure`: the full
   eq:airevolution with a porosity field ``φ = 1 − ρ_s`` in the Carman–Kozeny
   conductance of eq:diffconst, upwind advection by the bead velocity of the
   previous frame and the absolute-pressure compaction source
   ``−(p + P0)/φ ∇·v_g`` of its Bingham flow, written implicitly as a conductance
   (an explicit, lagged source is unstable on this grid), integrated by sparse-LU
   Crank–Nicolson);
2. the channel interface advances with the linear Bingham speed
   ``α_B (|∇P| − ∇P_c)₊`` on disordered thresholds (appendix A3,
   :mod:`~pde_granular.virtual.growth`): how many cells open follows from the
   speeds and the frame time, so growth depends on ``p_in`` and on the pressure
   field. Interface cells whose packing component could not take their beads (it is
   jammed throughout) do not open; interface cells the flow has emptied (solid
   fraction below ``open_fraction``) open too;
3. the new channel is injected into the pressure (``p_in`` in its cells), the stored
   pressure of the frame;
4. the beads move with the Bingham law of that pressure and the same ``α_B``; the
   excess of solid fraction over the poured packing spreads into the packing at
   ``compaction_diffusivity`` (:mod:`~pde_granular.virtual.compressibility`: the
   packing is compressible below random close packing); where the solid fraction
   would still exceed random close packing ``packing_limit`` the flow is projected to
   be incompressible (:mod:`~pde_granular.virtual.granular_flow`);
5. the frame is rendered from the displaced tracer beads and the new channel
   (:mod:`~pde_granular.virtual.render`).

So frame k shows channel k, the pressure truth of frame k is the one a reconstruction
from the images gets when it applies channel k from ``t = k Δt`` on, and the bead
displacement between frames k − 1 and k is the velocity of frame k times Δt.
Frame 0 is the undisturbed packing (no channel, the reference of the 30 %
segmentation rule and of the Lagrangian displacements).

The rheology is prescribed, not emergent: the mobility ramps linearly as the paper's
fit α = 9.8e-7 (t/t_c) m²/(Pa s) (eq:alphafit) up to ``α_B`` at
``fluidisation_time`` (0.24 s, the median of the paper's t_c) and then stays constant,
and the threshold field is frozen; the paper's fitted ∇P_c falls in time (eq:thresh),
which the model reproduces only through the mobilised area. The truth
file keeps the prescribed ``mobility`` and ``threshold_gradient`` for the comparison
of the analysis with the truth; the analysis never reads them. The coupling is
explicit: the pressure of a frame uses the bead velocity of the previous frame.

Known limits: the channel is resolved by whole cells of the forward grid, so a flat
interface crosses a whole row of cells at once and hands that row's beads to the
next in one frame (at 100–250 kPa the inlet rows do so within a frame, which sets the
largest ∇·v of a run); the jammed zone is rigid (no friction or stick-slip); the
compaction diffusivity is a constant, not a law of the granular stress; beads cannot
leave through the outlet mesh.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy import ndimage

from ..validation import check_positive
from ..geometry import HeleShawCell
from ..io.netcdf import FrameWriter
from ..io.schema import truth_file_schema
from ..material import ATMOSPHERIC_PRESSURE, INITIAL_SOLID_FRACTION, diffusivity as _diffusivity
from . import growth as _growth
from .granular_flow import (
    RANDOM_CLOSE_PACKING,
    admissible_growth,
    advect_points,
    extend_into_channel,
    flow_step,
    interpolate_field,
)
from .truth_pressure import TruthPressure
from .camera import Camera
from .speckle import SpecklePattern
from .render import (
    ImageGeometry,
    channel_mask_image,
    tracer_pattern,
    write_tiff,
)

#: ``D_c`` [m²/s] of the packing's compressibility below random close packing
DEFAULT_COMPACTION_DIFFUSIVITY = 0.1
#: sd of the poured solid fraction between 2.5 mm patches, and that patch size [m]
DEFAULT_SOLID_FRACTION_SPREAD = 0.0
PACKING_PATCH = 2.5e-3

__all__ = ["VirtualExperiment", "run_virtual_experiment", "load_virtual_experiment",
           "restrict", "blocked_by_jamming", "open_emptied", "poured_packing"]


def restrict(field, factor: int) -> np.ndarray:
    """Average ``factor × factor`` blocks of the trailing two axes (fine → coarse grid).

    NaN values (e.g. channel cells of a velocity) are left out of their block's mean;
    a block of NaN gives NaN.
    """
    f = np.asarray(field, dtype=float)
    factor = int(factor)
    if factor == 1:
        return f.copy()
    nx, ny = f.shape[-2:]
    if nx % factor or ny % factor:
        raise ValueError(f"grid {nx} x {ny} is not divisible by the refinement {factor}")
    blocks = f.reshape(f.shape[:-2] + (nx // factor, factor, ny // factor, factor))
    count = np.sum(np.isfinite(blocks), axis=(-3, -1))
    total = np.nansum(blocks, axis=(-3, -1))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def open_emptied(channel_mask, solid_fraction, open_fraction: float, blocked=None) -> np.ndarray:
    """The channel plus the nearly empty cells connected to it.

    Beads that flow away leave cells with hardly any beads; where such cells touch the
    channel (or the inlet face) through other such cells they are air, i.e. channel.
    """
    mask = np.asarray(channel_mask, dtype=bool)
    low = (np.asarray(solid_fraction) < open_fraction) & ~mask
    if blocked is not None:
        low &= ~np.asarray(blocked, dtype=bool)
    if not low.any():
        return mask.copy()
    seeds = np.zeros_like(mask)
    seeds[0] = True  # the inlet face is air
    seeds |= mask
    labels, _ = ndimage.label(low | mask)
    touching = np.unique(labels[(seeds & (low | mask)) | (_growth.interface_cells(mask) & low)])
    reach = np.isin(labels, touching[touching > 0]) & low
    return mask | reach


def poured_packing(shape, spacing, mean: float, spread: float, rng) -> np.ndarray:
    """The poured packing's solid fraction [1] on a grid of ``spacing`` [m]: ``mean``
    plus Gaussian patches of sd ``spread`` per 2.5 mm × 2.5 mm, cut at ±3 sd (see
    ``solid_fraction_spread`` of :func:`run_virtual_experiment`)."""
    dx, dy = spacing
    sd = spread * PACKING_PATCH / np.sqrt(dx * dy)
    if sd == 0:
        return np.full(shape, float(mean))
    return mean + sd * np.clip(rng.standard_normal(shape), -3.0, 3.0)


def blocked_by_jamming(channel_mask, solid_fraction, cell_area: float,
                       packing_limit: float) -> np.ndarray:
    """Packing cells that may not open because their packing cannot take the beads.

    The beads of an invaded cell go into the packing component (face-connected
    packing cells) it belongs to; when the free room ``Σ (ρ_max − ρ) A`` of that
    component is smaller than the beads of all its interface cells, none of them
    opens. This keeps the jamming projection solvable: it never meets a jammed zone
    enclosed by walls and channel.
    """
    mask = np.asarray(channel_mask, dtype=bool)
    rho = np.asarray(solid_fraction, dtype=float)
    itf = _growth.interface_cells(mask)
    labels, n = ndimage.label(~mask)
    if n == 0:
        return np.zeros_like(mask)
    index = np.arange(1, n + 1)
    room = ndimage.sum(np.clip(packing_limit - rho, 0, None) * cell_area, labels, index)
    need = ndimage.sum(np.where(itf, rho * cell_area, 0.0), labels, index)
    full = np.zeros(n + 1, dtype=bool)
    full[1:] = room < need
    return itf & full[labels]


@dataclass
class VirtualExperiment:
    """Paths and in-memory ground truth of a virtual experiment.

    Attributes
    ----------
    output_dir, frames_dir, truth_path : Path
        Output folder, folder of TIFF frames, truth NetCDF file.
    frame_paths : list of Path
        One TIFF per frame, frame 0 first.
    cell : HeleShawCell
        The forward model's grid (``refinement`` times finer than the analysis grid).
    geometry : ImageGeometry
        Pixel geometry of the frames.
    times : numpy.ndarray (n_frames,)
        Frame times [s].
    channel_masks : numpy.ndarray of bool (n_frames, nx, ny)
        Channel on the grid.
    channel_masks_image : numpy.ndarray of bool (n_frames, rows, cols)
        Channel in pixels.
    pressure : numpy.ndarray of float32 (n_frames, nx, ny)
        Pore overpressure at each frame time, channel at ``p_in`` [Pa].
    velocity : numpy.ndarray of float32 (n_frames, 2, nx, ny)
        Bead velocity during the frame ending at each time [m/s] (NaN in the channel).
    displacement : numpy.ndarray of float32 (n_frames, 2, nx, ny)
        Total Lagrangian displacement of the beads that started at each cell centre [m].
    solid_fraction : numpy.ndarray of float64 (n_frames, nx, ny)
        Solid area fraction (0 in the channel).
    mobility : numpy.ndarray (n_frames,)
        ``α_B = h²/μ_B`` of each frame [m²/(Pa s)] (prescribed).
    porosity, diffusivity, channel_area : numpy.ndarray (n_frames,)
        Porosity of eq:porosity, D of eq:diffconst [m²/s], channel area [m²].
    threshold : numpy.ndarray (nx, ny)
        Displacement threshold ``∇P_c`` [Pa/m].
    pattern : SpecklePattern
        The tracer beads at their reference (frame 0) positions [px].
    tracer_displacement : numpy.ndarray of float32 (n_frames, n_tracers, 2)
        Total Lagrangian displacement ``(u, v)`` of every tracer bead [px]; frame k
        draws tracer s at ``pattern.x[s] + u``, ``pattern.y[s] + v``.
    frames : numpy.ndarray or None
        The rendered frames (n_frames, rows, cols) when kept in memory.
    parameters : dict
        All run parameters.
    divergence : numpy.ndarray of float32 (n_frames, nx, ny) or None
        ``∇·v_g`` of each frame [s⁻¹] (NaN in the channel).
    refinement : int
        Forward cells per analysis cell along each axis.

    ``pressure``, ``velocity``, ``displacement``, ``solid_fraction`` and
    ``divergence`` are None for a run (or a reopening) with ``keep_fields=False``;
    ``truth.nc`` holds them.
    """

    output_dir: Path
    frames_dir: Path
    truth_path: Path
    frame_paths: list[Path]
    cell: HeleShawCell
    geometry: ImageGeometry
    times: np.ndarray
    channel_masks: np.ndarray
    channel_masks_image: np.ndarray
    pressure: np.ndarray | None
    velocity: np.ndarray | None
    displacement: np.ndarray | None
    solid_fraction: np.ndarray | None
    mobility: np.ndarray
    porosity: np.ndarray
    diffusivity: np.ndarray
    channel_area: np.ndarray
    threshold: np.ndarray
    pattern: SpecklePattern | None = None
    tracer_displacement: np.ndarray | None = None
    frames: np.ndarray | None = None
    parameters: dict[str, Any] = field(default_factory=dict)
    divergence: np.ndarray | None = None
    refinement: int = 1

    @property
    def n_frames(self) -> int:
        """Number of frames, frame 0 included."""
        return int(self.times.size)

    def on_grid(self, values, cell: HeleShawCell) -> np.ndarray:
        """A forward-grid field ``[..., nx, ny]`` averaged onto the coarser ``cell``."""
        factor = self.cell.shape[0] // cell.shape[0]
        if factor * cell.shape[0] != self.cell.shape[0] or \
                factor * cell.shape[1] != self.cell.shape[1]:
            raise ValueError(f"forward grid {self.cell.shape} is not a refinement of "
                             f"{cell.shape}")
        return restrict(values, factor)

    def open_truth(self):
        """The truth file as an :class:`xarray.Dataset` (close it when done)."""
        import xarray as xr

        return xr.open_dataset(self.truth_path)


def run_virtual_experiment(
    output_dir: str | os.PathLike,
    *,
    p_in: float = 200e3,
    n_frames: int = 150,
    length: float = 0.70,
    width: float = 0.32,
    spacing: float = 5e-3,
    image_shape: tuple[int, int] | None = None,
    pixel_size: float | None = 0.7e-3,
    frame_interval: float = 1e-3,
    refinement: int = 2,
    mobility: float = _growth.DEFAULT_MOBILITY,
    threshold_min: float = _growth.DEFAULT_THRESHOLD_MIN,
    threshold_max: float = _growth.DEFAULT_THRESHOLD_MAX,
    packing_limit: float = RANDOM_CLOSE_PACKING,
    fluidisation_time: float = _growth.DEFAULT_FLUIDISATION_TIME,
    flow_threshold_length: float = 2.5e-3,
    flow_threshold_factor: float = 0.2,
    solid_fraction0: float = INITIAL_SOLID_FRACTION,
    solid_fraction_spread: float = DEFAULT_SOLID_FRACTION_SPREAD,
    gap: float = 1e-3,
    tracer_fraction: float = 0.1,
    noise: float = 0.01,
    blur: float = 0.0,
    bit_depth: int = 8,
    camera: Camera | None = None,
    seed: int = 0,
    pressure_substeps: int = 4,
    coupling: bool = True,
    coupling_length: float = 5e-3,
    open_fraction: float = 0.35,
    compaction_diffusivity: float = DEFAULT_COMPACTION_DIFFUSIVITY,
    write_frames: bool = True,
    keep_frames: bool = False,
    keep_fields: bool = True,
    progress: bool = True,
    truth_points: tuple[Any, Any] | None = None,
    truth_fields_every: int = 1,
    truth_displacement_every: int = 1,
) -> VirtualExperiment:
    """Run a virtual injection experiment and write its frames and ground truth.

    Parameters
    ----------
    output_dir : path
        Receives ``frames/frame_NNNN.tif`` and ``truth.nc``; earlier
        ``frames/frame_*.tif`` files there are removed first.
    p_in : float
        Injection overpressure [Pa] (paper: 5–250 kPa).
    n_frames : int
        Number of frames including the undisturbed frame 0.
    length, width : float
        Packing size [m] (paper: 0.70 × 0.32 m).
    spacing : float
        Grid spacing of the *analysis* [m] (default 5 mm; the paper's grid is 2 mm).
        The forward model runs on ``spacing / refinement``.
    image_shape : (rows, cols), optional
        Frame size; the image spans the packing. Default: from ``pixel_size``.
    pixel_size : float, optional
        Camera scale [m/px] used when ``image_shape`` is not given; default the
        paper's 0.7 mm, i.e. 457 × 1000 px frames of the 0.70 × 0.32 m packing (the
        frames span the packing). With both given they must agree.
    frame_interval : float
        Time between frames [s] (paper: 1 ms).
    refinement : int
        Forward cells per analysis cell along each axis (at least 1; 2 by default, so
        the truth is on a grid twice as fine as the analysis).
    mobility : float
        Bingham mobility ``α_B = h²/μ_B`` [m²/(Pa s)] of the beads and the interface
        (eq:Bingham, appendix A3).
    threshold_min, threshold_max : float
        ``∇P_min`` and ``∇P_max`` [Pa/m] of the flat threshold disorder (eq:DBM_1).
    packing_limit : float
        Random close packing: the largest solid fraction (0.64).
    fluidisation_time : float
        The mobility ramps up linearly from 0 to ``mobility`` over this time [s]
        (prescribed, after the paper's α = 9.8e-7 t/t_c m²/(Pa s) of eq:alphafit and
        eq:effvisc1; default 0.24 s, the median of its t_c); 0 for none. The ramp is
        what keeps the early bead flow at the paper's speeds: with the full α_B
        after 10 ms, ∇·v reached 70 s⁻¹ at the 14 mm DIC scale (paper: 2.5 s⁻¹).
    flow_threshold_length : float
        The bulk flow feels the threshold averaged over this length [m] (Gaussian
        width): beads in contact drag their neighbours, so the bulk velocity is not
        the cell-by-cell Bingham law of uncorrelated thresholds; the interface feels
        each cell's own threshold (appendix A3). 0 uses the raw field.
    flow_threshold_factor : float
        Bulk flow threshold relative to the interface threshold. Opening a channel
        empties a cell against the confinement of the plates; shearing the packing
        ahead of it takes less: the paper's bulk fit gives 1–2 kPa/cm at t_c
        (Fig. frontD) where tips grow at 40–60 kPa/cm.
    solid_fraction0 : float
        Initial solid fraction ρ_s0 (the mean of the poured packing).
    solid_fraction_spread : float
        Standard deviation of the poured packing's solid fraction from one
        2.5 mm × 2.5 mm patch to the next (Gaussian, independent patches, cut at
        ±3 sd); on the forward grid it scales as ``2.5 mm / sqrt(Δx Δy)``, as the
        mean of independent patches does. Each cell rests at its own poured fraction:
        the compaction spreading moves only what is added to it. 0 (default) pours a
        uniform packing. On a uniform packing the cells of the planar interface's
        first row thin alike and open in the same frame: at 250 kPa (seed 0) 125 of
        its 128 cells, whose beads compact the packing ahead at 48 s⁻¹ (14 mm scale) in
        that one frame against 6 s⁻¹ in a typical one. With 0.02 (4.5 % of
        ρ_s0 = 0.44; the paper's ± 0.04 is the spread between experiments) the
        openings spread over about ten frames and that peak falls to 19 s⁻¹, but the
        channel's edge is more ragged: on the realistic-camera films of
        ``tests/trackers/test_segmentation_films.py`` the segmentation's IoU falls
        from 0.97 to 0.93 (mean over frames, seeds 0 and 1).
    gap : float
        Cell gap h [m], for ``μ_B = h²/α_B``.
    tracer_fraction : float
        Area fraction of black tracer beads.
    noise, blur : float
        Sensor noise (fraction of full scale) and optical blur [px] of the ideal
        camera used when ``camera`` is None.
    camera : Camera, optional
        Light, optics and sensor (:class:`~pde_granular.virtual.camera.Camera`; its
        defaults are a realistic lab film). None: ``Camera.ideal(noise, blur,
        bit_depth)``, the renderer on which the 30 % rule is exact.
    bit_depth : int
        Bits per pixel of the TIFF frames.
    seed : int
        Seed of every random choice (threshold disorder, tracers, noise).
    pressure_substeps : int
        Crank–Nicolson steps per frame of the truth pressure.
    coupling : bool
        Feed the bead velocity back into the pressure (advection and compaction
        source); False gives the rigid-medium diffusion with the porosity field.
    coupling_length : float
        Gaussian width [m] over which the bead velocity and its divergence are
        averaged before they enter the pressure (0: cell by cell).
    open_fraction : float
        Cells whose solid fraction the flow has lowered below this value open as
        channel when they are connected to the channel through such cells (their
        remaining beads are pushed into the packing like those of grown cells); 0
        disables it. Default 0.35: below the spread of the poured packing
        (ρ_s = 0.44 ± 0.04 in the paper) a cell has lost its contact network. With
        0.2 the flow thinned the inlet side to ρ_s ≈ 0.2, whose Carman–Kozeny
        diffusivity (φ = 0.8) carried the pressure past the interface, so its
        gradient fell below every threshold and the channel stayed a strip.
    compaction_diffusivity : float
        ``D_c`` [m²/s] of the packing's compressibility below random close packing
        (:mod:`~pde_granular.virtual.compressibility`): an excess of solid fraction
        above the cell's poured solid fraction spreads into the packing at this
        diffusivity, so the compaction is distributed over a zone instead of a one-cell shock at the
        jamming front (prescribed, a property of the packing). 0 switches it off.
    write_frames : bool
        Write the TIFF frames (the truth file is always written).
    keep_frames : bool
        Also keep the rendered frames in memory (``VirtualExperiment.frames``).
    keep_fields : bool
        Keep every frame's grid fields (pressure, velocity, divergence, displacement,
        solid fraction) in the returned experiment (default). False keeps one frame
        of them while the run goes and returns None for them, for a caller that reads
        the truth from ``truth.nc``: at paper scale they are 7.2 GB.
    progress : bool
        Show a tqdm progress bar.
    truth_points : (rows, cols) of increasing 1-D int arrays, optional
        Pixel rows and columns [px] at whose crossings ``truth.nc`` keeps the
        frame-to-frame displacements ``displacement_*_image``, e.g. the subset
        centres of the DIC that will be checked against them; they are then on dims
        ``time, row_sample, col_sample`` with these pixel indices as coordinates
        (select by label). None keeps every pixel on ``time, row, col``. The
        channel mask image is always complete.
    truth_fields_every : int
        ``truth.nc`` keeps the fields that no check reads frame by frame
        (:data:`pde_granular.io.schema.TRUTH_SPARSE_FIELDS`: velocities, divergence,
        total displacement images, tracer displacements) at every
        n-th frame and the last one; the other records hold the fill value (NaN).
        The returned :class:`VirtualExperiment` has all frames. 1 (default) keeps
        every frame.
    truth_displacement_every : int
        ``truth.nc`` keeps the grid's total Lagrangian displacements
        (``total_displacement_x``, ``_y``), which the compaction-front check reads,
        at every n-th frame and the last one, NaN in the other records: a total holds
        the whole history, so the frames left out lose nothing the stored ones do not
        have. 1 (default) keeps every frame; the returned experiment has all frames.

    Returns
    -------
    VirtualExperiment
    """
    from tqdm.auto import tqdm

    p_in = check_positive("p_in", p_in)
    if int(n_frames) != n_frames or n_frames < 2:
        raise ValueError(
            f"`n_frames` must be an integer >= 2 (frame 0 plus growth), got {n_frames!r}"
        )
    n_frames = int(n_frames)
    frame_interval = check_positive("frame_interval", frame_interval)
    if int(refinement) != refinement or refinement < 1:
        raise ValueError(f"`refinement` must be a positive integer, got {refinement!r}")
    refinement = int(refinement)
    check_positive("mobility", mobility, allow_zero=True)
    open_fraction = check_positive("open_fraction", open_fraction, allow_zero=True)
    if open_fraction >= solid_fraction0:
        raise ValueError(
            f"`open_fraction` ({open_fraction}) must be below `solid_fraction0` "
            f"({solid_fraction0}), or every cell would open at once"
        )
    solid_fraction_spread = check_positive("solid_fraction_spread", solid_fraction_spread,
                                           allow_zero=True)
    if not solid_fraction0 < packing_limit <= 1.0:
        raise ValueError(
            f"`packing_limit` ({packing_limit}) must lie above `solid_fraction0` "
            f"({solid_fraction0}) and at most 1"
        )
    if pixel_size is None and image_shape is not None:
        pixel_size_cell = length / float(image_shape[1]) if len(image_shape) == 2 else 0.7e-3
    else:
        pixel_size_cell = pixel_size if pixel_size is not None else 0.7e-3
    analysis_cell = HeleShawCell(length=length, width=width, spacing=spacing, gap=gap,
                                 pixel_size=pixel_size_cell)
    cell = HeleShawCell(length=length, width=width, spacing=spacing / refinement, gap=gap,
                        pixel_size=pixel_size_cell)
    if cell.shape != tuple(refinement * n for n in analysis_cell.shape):
        raise ValueError(
            f"the forward grid {cell.shape} at spacing {spacing / refinement} m is not "
            f"{refinement} x the analysis grid {analysis_cell.shape}; choose a spacing "
            "that divides the cell"
        )
    if image_shape is None:
        if pixel_size is None:
            raise ValueError("give `image_shape` or `pixel_size`")
        image_shape = cell.image_shape()
    elif pixel_size is not None:
        expected = cell.image_shape()
        if any(abs(a - b) > 1 for a, b in zip(image_shape, expected)):
            raise ValueError(
                f"`image_shape` {tuple(image_shape)} does not match `pixel_size` = "
                f"{pixel_size} m on a {width} × {length} m packing (expected about "
                f"{expected}); give only one of them"
            )
    geometry = ImageGeometry(cell, image_shape)
    if camera is None:
        camera = Camera.ideal(noise=noise, blur=blur, bit_depth=bit_depth)
    elif not isinstance(camera, Camera):
        raise TypeError(f"`camera` must be a Camera, got {type(camera).__name__}")
    noise, blur, bit_depth = camera.read_noise, camera.blur, camera.bit_depth
    rng = np.random.default_rng(seed)
    # independent streams, so that e.g. switching noise off keeps the same channel
    rng_threshold, rng_packing, rng_tracers, rng_noise = rng.spawn(4)

    output_dir = Path(output_dir)
    frames_dir = output_dir / "frames"
    truth_path = output_dir / "truth.nc"
    output_dir.mkdir(parents=True, exist_ok=True)
    digits = max(4, len(str(n_frames - 1)))
    if write_frames and frames_dir.is_dir():
        # frames of an earlier, longer run would otherwise mix with this one's
        for old_frame in frames_dir.glob("frame_*.tif"):
            old_frame.unlink()

    shape = cell.shape
    dx, dy = cell.spacings
    threshold = _growth.threshold_field(shape, rng_threshold, minimum=threshold_min,
                                        maximum=threshold_max)
    flow_threshold = flow_threshold_factor * threshold
    if flow_threshold_length > 0:
        flow_threshold = ndimage.gaussian_filter(
            flow_threshold, (flow_threshold_length / dx, flow_threshold_length / dy),
            mode="nearest")
    stepper = TruthPressure(shape, (dx, dy), p_in, substeps=pressure_substeps)
    pattern = tracer_pattern(geometry, rng_tracers, tracer_fraction=tracer_fraction)

    # material points: tracers, pixel centres (image truth), cell centres (grid truth)
    tx0, ty0 = geometry.to_metres(pattern.x, pattern.y)
    px0, py0 = (a.ravel() for a in geometry.pixel_centres())
    gx0, gy0 = (a.ravel() for a in np.meshgrid(cell.x, cell.y, indexing="ij"))
    tx, ty, px, py, gx, gy = (a.copy() for a in (tx0, ty0, px0, py0, gx0, gy0))

    parameters = dict(
        p_in=p_in, n_frames=n_frames, length=length, width=width, spacing=spacing,
        image_rows=geometry.shape[0], image_cols=geometry.shape[1],
        pixel_size_x=geometry.pixel_size_x, pixel_size_y=geometry.pixel_size_y,
        frame_interval=frame_interval, refinement=refinement, mobility=mobility,
        threshold_min=threshold_min, threshold_max=threshold_max,
        packing_limit=packing_limit, fluidisation_time=fluidisation_time,
        flow_threshold_length=flow_threshold_length,
        flow_threshold_factor=flow_threshold_factor,
        solid_fraction0=solid_fraction0, solid_fraction_spread=solid_fraction_spread,
        gap=gap, tracer_fraction=tracer_fraction,
        noise=noise, blur=blur, bit_depth=bit_depth, seed=seed,
        pressure_substeps=pressure_substeps, coupling=int(bool(coupling)),
        coupling_length=coupling_length,
        open_fraction=open_fraction, compaction_diffusivity=compaction_diffusivity,
    )
    coords = {
        "x": (cell.x, "m", "cell-centre position along the flow (x = 0 at the inlet) of "
              "the forward grid, finer than the analysis grid by `refinement`"),
        "y": (cell.y, "m", "cell-centre position across the flow of the forward grid"),
        "row": (np.arange(geometry.shape[0]), "px",
                "image row; its pixel centre is at y = (row + 1/2) pixel_size_y"),
        "col": (np.arange(geometry.shape[1]), "px",
                "image column; its pixel centre is at x = (col + 1/2) pixel_size_x"),
        "tracer": (np.arange(len(pattern)), "1", "index of the black tracer bead"),
    }
    attrs = dict(parameters)
    attrs["bit_depth"] = "none" if bit_depth is None else bit_depth
    attrs.update(camera.as_attrs())
    attrs.update(
        title="virtual pneumatic fracturing experiment: ground truth",
        model="linear Bingham interface growth on disordered thresholds (appendix A3), "
              "Bingham bead flow (eq:Bingham), compressible below random close packing "
              "(excess solid fraction spreading at compaction_diffusivity) and jamming at it, "
              "pressure of eq:airevolution with the absolute-pressure compaction source "
              "and a porosity field (eq:diffconst), sparse-LU Crank-Nicolson",
        p_in_units="Pa", threshold_units="Pa m-1", mobility_units="m2 Pa-1 s-1",
        compaction_diffusivity_units="m2 s-1",
        grid_spacing=dx, grid_spacing_units="m", analysis_spacing=spacing,
        rheology="prescribed: constant mobility and frozen threshold field",
    )
    if int(truth_fields_every) != truth_fields_every or truth_fields_every < 1:
        raise ValueError(f"`truth_fields_every` must be a whole number >= 1, got "
                         f"{truth_fields_every!r}")
    truth_fields_every = int(truth_fields_every)
    if int(truth_displacement_every) != truth_displacement_every or truth_displacement_every < 1:
        raise ValueError(f"`truth_displacement_every` must be a whole number >= 1, got "
                         f"{truth_displacement_every!r}")
    truth_displacement_every = int(truth_displacement_every)
    sampled = _truth_pixels(truth_points, geometry.shape)
    if sampled is not None:
        coords["row_sample"] = (sampled[0], "px", "image row of a pixel the DIC samples "
                                "(a subset centre)")
        coords["col_sample"] = (sampled[1], "px", "image column of a pixel the DIC "
                                "samples (a subset centre)")
    attrs["truth_fields_every"] = truth_fields_every
    attrs["truth_displacement_every"] = truth_displacement_every
    # zlib level 6: 7 % smaller than level 1; the forward model's own second per frame
    # dwarfs the extra 0.05 s of compression
    writer = FrameWriter(truth_path, coords,
                         truth_file_schema(p_in, sampled=sampled is not None,
                                           every=truth_fields_every,
                                           displacement_every=truth_displacement_every),
                         attrs, complevel=6)
    writer.write_static(threshold_gradient=threshold, flow_threshold_gradient=flow_threshold,
                        tracer_col=pattern.x, tracer_row=pattern.y)

    times = np.arange(n_frames) * frame_interval
    masks = np.zeros((n_frames,) + shape, dtype=bool)
    masks_img = np.zeros((n_frames,) + geometry.shape, dtype=bool)
    # The history of every frame is float32, like truth.nc (whose rounding is coarser
    # still): at paper scale it is 1000 frames of 224 000 cells, 12.5 GB at float64 on
    # a 24 GB machine. The live state the model steps stays float64; the solid
    # fraction's history too, for bead mass conserved to round-off frame by frame.
    depth = n_frames if keep_fields else 1
    pressure = np.zeros((depth,) + shape, dtype=np.float32)
    velocity = np.zeros((depth, 2) + shape, dtype=np.float32)
    divergence = np.zeros((depth,) + shape, dtype=np.float32)
    displacement = np.zeros((depth, 2) + shape, dtype=np.float32)
    solid = np.zeros((depth,) + shape)
    mobility_k = np.zeros(n_frames)
    porosity = np.zeros(n_frames)
    diffusivity = np.zeros(n_frames)
    area = np.zeros(n_frames)
    frames = np.zeros((n_frames,) + geometry.shape, dtype=camera.dtype) if keep_frames else None
    frame_paths: list[Path] = []
    tracer_disp = np.zeros((n_frames, len(pattern), 2), dtype=np.float32)

    rho = poured_packing(shape, (dx, dy), solid_fraction0, solid_fraction_spread, rng_packing)
    # each cell rests at its own poured fraction: only beads added to it compact it
    poured = rho.copy()
    if rho.min() <= open_fraction or rho.max() >= packing_limit:
        raise ValueError(
            f"`solid_fraction_spread` ({solid_fraction_spread}) pours cells outside "
            f"(open_fraction, packing_limit) = ({open_fraction}, {packing_limit}); make "
            "it smaller")
    mask = np.zeros(shape, dtype=bool)
    fill = np.zeros(shape)
    exposure = camera.start(geometry.shape, n_frames, rng_noise)
    # per frame, for the truth's attributes whether or not the fields are kept
    bead_area = np.zeros(n_frames)
    densest = np.zeros(n_frames)
    counters = dict(projection_solves=0, overflow=0.0, growth_substeps=0, blocked_frames=0)

    def record(k, vel, div, vel_img, inc_img):
        i = k if keep_fields else 0
        masks[k] = mask
        masks_img[k] = channel_mask_image(mask, geometry)
        pressure[i] = stepper.pressure
        velocity[i] = vel
        velocity[i][:, mask] = np.nan
        divergence[i] = div
        divergence[i][mask] = np.nan
        displacement[i, 0] = (gx - gx0).reshape(shape)
        displacement[i, 1] = (gy - gy0).reshape(shape)
        displacement[i][:, mask] = np.nan
        solid[i] = rho
        bead_area[k] = float(rho.sum()) * dx * dy
        densest[k] = rho.max()
        area[k] = np.count_nonzero(mask) * dx * dy
        packing = ~mask
        # mean porosity of the packing and the D it gives (eq:diffconst); the
        # pressure itself uses the porosity field
        porosity[k] = 1.0 - float(rho[packing].mean()) if packing.any() else np.nan
        diffusivity[k] = float(_diffusivity(porosity[k])) if packing.any() else np.nan
        # material now inside the channel has left the packing: no displacement truth
        pi, pj = geometry.cell_index(px, py)
        gone_px = mask[pi, pj].reshape(geometry.shape)
        tot_u = ((px - px0) / geometry.pixel_size_x).reshape(geometry.shape)
        tot_v = ((py - py0) / geometry.pixel_size_y).reshape(geometry.shape)
        tot_u[gone_px] = np.nan
        tot_v[gone_px] = np.nan
        lam = mobility_k[k]
        disp_px = np.stack([(tx - tx0) / geometry.pixel_size_x,
                            (ty - ty0) / geometry.pixel_size_y], axis=1)
        tracer_disp[k] = disp_px
        increments = dict(displacement_x_image=inc_img[0], displacement_y_image=inc_img[1])
        if sampled is not None:
            increments = {name: values[np.ix_(*sampled)] for name, values in increments.items()}
        fields = {}
        if k % truth_fields_every == 0 or k == n_frames - 1:
            fields = dict(velocity_x=velocity[i, 0], velocity_y=velocity[i, 1],
                          velocity_divergence=divergence[i],
                          total_displacement_x_image=tot_u, total_displacement_y_image=tot_v,
                          tracer_displacement_x=disp_px[:, 0], tracer_displacement_y=disp_px[:, 1])
        if k % truth_displacement_every == 0 or k == n_frames - 1:
            fields.update(total_displacement_x=displacement[i, 0],
                          total_displacement_y=displacement[i, 1])
        writer.append(
            times[k],
            # the solid fraction every frame: the jamming limit is checked per frame
            channel_mask=masks[k].astype(np.int8), pressure=pressure[i], solid_fraction=rho,
            mobility=lam,
            bingham_viscosity=gap**2 / lam if lam > 0 else np.inf,
            channel_area=area[k], porosity=porosity[k], diffusivity=diffusivity[k],
            channel_mask_image=masks_img[k].astype(np.int8),
            **increments, **fields,
        )
        image = exposure.frame(k, pattern, disp_px, masks_img[k])
        if frames is not None:
            frames[k] = image
        if write_frames:
            frame_paths.append(write_tiff(frames_dir / f"frame_{k:0{digits}d}.tif", image))

    zero_img = np.zeros((2,) + geometry.shape)
    vel = np.zeros((2,) + shape)
    div = np.zeros(shape)
    cond_c = np.zeros(shape)
    spreading_div = np.zeros(shape)
    try:
        record(0, vel, div, zero_img, zero_img)
        bar = tqdm(total=n_frames - 1, desc="virtual experiment", unit="frame",
                   disable=not progress)
        for k in range(1, n_frames):
            old = mask
            phi = np.where(old, 1.0, 1.0 - rho)
            if coupling and coupling_length > 0:
                # advection sees the bead motion averaged over a few cells
                sig = (coupling_length / dx, coupling_length / dy)
                vel_c = np.stack([ndimage.gaussian_filter(c, sig, mode="nearest") for c in vel])
            else:
                vel_c = vel
            # the compaction source: the Bingham flow's part implicit (as a
            # conductance), the spreading's part lagged (smooth, and it does not follow
            # the pressure); the projection's part, a shock at the jamming front, is
            # left out: fed back lagged it is unstable
            p = stepper.advance(frame_interval, phi,
                                velocity=vel_c if coupling else None,
                                divergence=spreading_div if coupling else None,
                                compaction_conductance=cond_c if coupling else None)
            blocked = blocked_by_jamming(old, rho, dx * dy, packing_limit)
            counters["blocked_frames"] += int(blocked.any())
            ramp = 1.0 if fluidisation_time <= 0 else min(1.0, times[k] / fluidisation_time)
            mobility_k[k] = mobility * ramp
            grown = _growth.advance_interface(old, fill, p, threshold, (dx, dy), p_in,
                                              frame_interval, mobility=mobility_k[k],
                                              blocked=blocked)
            counters["growth_substeps"] += grown.substeps
            mask, fill = grown.mask, grown.fill
            if open_fraction > 0:
                mask = open_emptied(mask, rho, open_fraction, blocked)
            # the packing must be able to take the beads of every opened cell
            mask = admissible_growth(rho, old, mask, dx * dy, packing_limit)
            fill[mask] = 0.0
            stepper.set_channel_mask(mask)
            step = flow_step(rho, old, mask, stepper.pressure, flow_threshold, (dx, dy),
                             frame_interval, mobility=mobility_k[k], p_in=p_in,
                             packing_limit=packing_limit,
                             compaction_diffusivity=compaction_diffusivity,
                             loose_fraction=poured, x_first=k % 2 == 1)
            rho, vel, div = step.solid_fraction, step.velocity, step.divergence
            spreading_div = step.spreading_divergence
            # the compaction source of the next frame, implicit: the Bingham flow is
            # v = −α_eff ∇p with the secant mobility α_eff = α_B (1 − ∇P_c/|∇P|)₊,
            # zero where the packing is jammed (there the projection keeps ∇·v = 0)
            ggx, ggy = _growth.grid_gradient(stepper.pressure, (dx, dy), p_in, 0.0, mask)
            gmag = np.hypot(ggx, ggy)
            with np.errstate(divide="ignore", invalid="ignore"):
                secant = np.where(gmag > 0, np.clip(1.0 - flow_threshold / gmag, 0.0, None), 0.0)
            secant[mask | step.jammed | (rho >= packing_limit - 1e-9)] = 0.0
            cond_c = mobility_k[k] * secant * (stepper.pressure + ATMOSPHERIC_PRESSURE)
            counters["projection_solves"] += step.solves
            counters["overflow"] += step.overflow
            # beads pushed out of the opening cells move with the packing beside them
            moving = extend_into_channel(step.velocity, mask, depth=2.0)
            prev_mask_img = channel_mask_image(old, geometry)
            vel_img = interpolate_field(moving, cell, px0.reshape(geometry.shape),
                                        py0.reshape(geometry.shape))
            inc_img = np.stack([vel_img[0] * frame_interval / geometry.pixel_size_x,
                                vel_img[1] * frame_interval / geometry.pixel_size_y])
            vel_img[:, channel_mask_image(mask, geometry)] = np.nan
            inc_img[:, prev_mask_img] = np.nan
            tx, ty = advect_points(tx, ty, moving, cell, frame_interval)
            px, py = advect_points(px, py, moving, cell, frame_interval)
            gx, gy = advect_points(gx, gy, moving, cell, frame_interval)
            record(k, step.velocity, step.divergence, vel_img, inc_img)
            bar.update(1)
        bar.close()
        writer.set_attrs(
            pressure_steps=stepper.solves,
            pressure_factorisations=stepper.factorisations,
            final_channel_area=float(area[-1]),
            max_solid_fraction=float(densest.max()),
            bead_area_initial=float(bead_area[0]),
            bead_area_final=float(bead_area[-1]),
            **counters,
        )
    finally:
        writer.close()

    return VirtualExperiment(
        output_dir=output_dir, frames_dir=frames_dir, truth_path=truth_path,
        frame_paths=frame_paths, cell=cell, geometry=geometry, times=times,
        channel_masks=masks, channel_masks_image=masks_img,
        pressure=pressure if keep_fields else None,
        velocity=velocity if keep_fields else None,
        displacement=displacement if keep_fields else None,
        solid_fraction=solid if keep_fields else None,
        mobility=mobility_k, porosity=porosity, diffusivity=diffusivity,
        channel_area=area, threshold=threshold, pattern=pattern,
        tracer_displacement=tracer_disp, frames=frames, parameters=parameters,
        divergence=divergence if keep_fields else None, refinement=refinement,
    )


def _truth_pixels(points, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray] | None:
    """The ``(rows, cols)`` of ``truth_points``, checked against the image ``shape``."""
    if points is None:
        return None
    rows, cols = (np.asarray(p) for p in points)
    for name, idx, n in (("rows", rows, shape[0]), ("cols", cols, shape[1])):
        if idx.ndim != 1 or idx.size == 0 or idx.dtype.kind not in "iu" or \
                idx.min() < 0 or idx.max() >= n or np.any(np.diff(idx) <= 0):
            raise ValueError(f"`truth_points` {name} must be a non-empty increasing 1-D "
                             f"array of pixel indices in [0, {n}), got {idx!r}")
    return rows.astype(np.int32), cols.astype(np.int32)


def load_virtual_experiment(output_dir: str | os.PathLike, *,
                            keep_fields: bool = True) -> VirtualExperiment:
    """Reopen a finished virtual experiment from its ``truth.nc`` and frames.

    A resumed run uses it instead of running the forward model again. The rendered
    frames are not loaded (``frames`` is None) and the speckle ``pattern`` is not
    restored (the truth file keeps the tracer positions only). Fields the file keeps
    every n-th frame only (``truth_fields_every``, ``truth_displacement_every``) are
    NaN in the other frames. With ``keep_fields=False`` the grid fields of every frame
    (pressure, velocity, divergence, displacement, solid fraction) are not read and
    are None, as in a run with ``keep_fields=False``.

    Raises
    ------
    FileNotFoundError, ValueError
        No truth file, or one that holds fewer frames than its run was asked for, or
        frames missing from ``frames/`` (the forward run did not finish).
    """
    import xarray as xr

    output_dir = Path(output_dir)
    truth_path = output_dir / "truth.nc"
    frames_dir = output_dir / "frames"
    if not truth_path.is_file():
        raise FileNotFoundError(f"{truth_path} does not exist; run the virtual experiment first")
    with xr.open_dataset(truth_path) as ds:
        attrs = dict(ds.attrs)
        n_frames = int(attrs["n_frames"])
        if ds.sizes["time"] != n_frames or "max_solid_fraction" not in attrs:
            raise ValueError(
                f"{truth_path} holds {ds.sizes['time']} of {n_frames} frames: the virtual "
                "experiment did not finish"
            )
        skip = () if keep_fields else _GRID_FIELDS
        data = {name: ds[name].values for name in ds.data_vars if name not in skip}
        times = ds["time"].values
    frame_paths = sorted(frames_dir.glob("frame_*.tif"))
    if len(frame_paths) != n_frames:
        raise ValueError(f"{frames_dir} holds {len(frame_paths)} of {n_frames} frames")
    parameters = {k: attrs[k] for k in (
        "p_in", "n_frames", "length", "width", "spacing", "image_rows", "image_cols",
        "pixel_size_x", "pixel_size_y", "frame_interval", "refinement", "mobility",
        "threshold_min", "threshold_max", "packing_limit", "fluidisation_time",
        "flow_threshold_length", "flow_threshold_factor", "solid_fraction0", "gap",
        "tracer_fraction", "noise", "blur", "bit_depth", "seed", "pressure_substeps",
        "coupling", "coupling_length", "open_fraction")}
    # truth files written before the compaction spreading existed had none
    parameters["compaction_diffusivity"] = float(attrs.get("compaction_diffusivity", 0.0))
    # and before the poured packing had its spread, it was uniform
    parameters["solid_fraction_spread"] = float(attrs.get("solid_fraction_spread", 0.0))
    refinement = int(attrs["refinement"])
    cell = HeleShawCell(length=float(attrs["length"]), width=float(attrs["width"]),
                        spacing=float(attrs["spacing"]) / refinement, gap=float(attrs["gap"]),
                        pixel_size=float(attrs["pixel_size_x"]))
    geometry = ImageGeometry(cell, (int(attrs["image_rows"]), int(attrs["image_cols"])))
    return VirtualExperiment(
        output_dir=output_dir, frames_dir=frames_dir, truth_path=truth_path,
        frame_paths=frame_paths, cell=cell, geometry=geometry, times=times,
        channel_masks=data["channel_mask"].astype(bool),
        channel_masks_image=data["channel_mask_image"].astype(bool),
        pressure=data.get("pressure"),
        velocity=_stacked(data, "velocity_x", "velocity_y", axis=1),
        displacement=_stacked(data, "total_displacement_x", "total_displacement_y", axis=1),
        solid_fraction=data.get("solid_fraction"), mobility=data["mobility"],
        porosity=data["porosity"], diffusivity=data["diffusivity"],
        channel_area=data["channel_area"], threshold=data["threshold_gradient"],
        tracer_displacement=np.stack([data["tracer_displacement_x"],
                                      data["tracer_displacement_y"]], axis=-1),
        parameters=parameters, divergence=data.get("velocity_divergence"),
        refinement=refinement,
    )


#: the per-frame grid fields of truth.nc that ``keep_fields=False`` leaves out
_GRID_FIELDS = ("pressure", "velocity_x", "velocity_y", "velocity_divergence",
                "total_displacement_x", "total_displacement_y", "solid_fraction")


def _stacked(data: dict, *names: str, axis: int) -> np.ndarray | None:
    if any(name not in data for name in names):
        return None
    return np.stack([data[name] for name in names], axis=axis)
