"""The whole virtual experiment: pressure, channel growth, bead motion and camera frames.

Every frame (``frame_interval`` = 1 ms, as the paper's 1000 frames/s camera):

1. the pore pressure (:class:`~pde_granular.PorePressurePDE`, Carman–Kozeny
   diffusivity of the current porosity, eq:diffconst and eq:porosity) diffuses for one
   frame with the channel of the previous frame held at ``p_in``;
2. the channel grows by the thresholded dielectric breakdown rule of
   :mod:`~pde_granular.virtual.growth`, driven by that diffusing field; interface
   cells that the bead flow has emptied (solid fraction below ``open_fraction``) open
   too;
3. the new channel is injected into the pressure (``p_in`` in its cells), the stored
   pressure of the frame;
4. the beads move with the Bingham field of that pressure, scaled so that the packing
   absorbs the opened channel (:mod:`~pde_granular.virtual.granular_flow`);
5. the frame is rendered from the displaced tracer beads and the new channel
   (:mod:`~pde_granular.virtual.render`).

So frame k shows channel k, the pressure truth of frame k is the one a reconstruction
from the images gets when it applies channel k from ``t = k Δt`` on, and the bead
displacement between frames k − 1 and k is the velocity of frame k times Δt.

The model is sane, not calibrated: its purpose is ground truth for the analysis
chain. Frame 0 is the undisturbed packing (no channel, the reference of the 30 %
segmentation rule and of the Lagrangian displacements).

Known limits of the model: the channel is resolved by whole grid cells; the
bead velocity is prescribed (Bingham shape times the bead-conserving mobility), so
the solid fraction that follows from it by exact mass conservation has no jamming
limit and exceeds random close packing (0.64) in a few per cent of the cells where
the flow converges (the file attribute ``max_solid_fraction`` reports the largest
value); the pressure is the rigid-medium diffusion of eq:Diffusion with the
porosity of eq:porosity, not coupled back to the bead velocity. Nothing jams: with
the defaults at 200 kPa the tip crosses the cell in about 250 frames and the
channel then reaches the outlet; at 50 kPa (measured: 10 cells in 300 frames) the
coarse-grid gradients stay below the paper's early threshold of 10–15 kPa/cm and
the channel hardly grows (lower ``threshold_mean`` for such runs).

The pressure is advanced frame by frame with the project's exponential integrator
(exact for each frame's linear system to a relative tolerance of 1e-6) or, on
request, with explicit Euler steps of the PDE's compiled rate kernel; on the coarse
grids of a virtual scene either costs milliseconds per frame.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numba as nb
import numpy as np

from ..validation import check_positive
from ..geometry import HeleShawCell
from ..io.netcdf import FrameWriter
from ..io.schema import TRUTH_VARIABLES
from ..material import INITIAL_SOLID_FRACTION, porosity_from_channel_area
from ..pdes.pore_pressure import PorePressurePDE
from . import growth as _growth
from .granular_flow import (
    advect_points,
    bingham_direction_field,
    compaction_step,
    extend_into_channel,
    interpolate_field,
    pressure_gradient_with_channel,
)
from .camera import Camera
from .speckle import SpecklePattern
from .render import (
    ImageGeometry,
    channel_mask_image,
    tracer_pattern,
    write_tiff,
)

__all__ = ["VirtualExperiment", "run_virtual_experiment", "load_virtual_experiment", "PressureStepper"]

# safety factor on the explicit Euler limit dt < 2/ρ
_EULER_SAFETY = 0.9


class PressureStepper:
    """Advance a :class:`PorePressurePDE` frame by frame.

    Both methods read the PDE's live mask and diffusivity buffers, so channel and
    porosity updates between frames need no recompilation.

    Parameters
    ----------
    pde : PorePressurePDE
    state : numpy.ndarray, shape (nx, ny), optional
        Initial pressure [Pa] (default: zero, with the channel at ``p_in``).
    method : {"exponential", "euler"}
        ``"exponential"``: the project's exponential integrator
        (:class:`~pde_granular.solvers.ExponentialSolver`), exact for the frame's
        linear system up to ``tolerance``. ``"euler"``: explicit Euler steps of the
        PDE's compiled rate kernel at 0.9 times the stability (and positivity) limit
        ``2/ρ``; first order in time.
    tolerance : float
        Error allowed per frame relative to ``p_in`` (exponential method).
    """

    def __init__(self, pde: PorePressurePDE, state: np.ndarray | None = None, *,
                 method: str = "exponential", tolerance: float = 1e-6):
        from pde import ScalarField

        if method not in ("exponential", "euler"):
            raise ValueError(f"`method` must be 'exponential' or 'euler', got {method!r}")
        self.pde = pde
        self.method = method
        shape = pde.cell.shape
        data = np.zeros(shape) if state is None else np.array(state, dtype=float)
        if data.shape != shape:
            raise ValueError(f"`state` must have the grid shape {shape}, got {data.shape}")
        pde.enforce_mask(data)
        self._field = ScalarField(pde.cell.grid, data, label="pressure")
        self.steps = 0
        self.time = 0.0
        if method == "exponential":
            from ..solvers import ExponentialSolver

            self._solver = ExponentialSolver(pde, tolerance=tolerance)
            self._stepper = self._solver.make_stepper(self._field)
        else:
            self._buffer = np.empty(shape)
            self._advance = _make_euler(pde.make_rate_kernel())

    @property
    def pressure(self) -> np.ndarray:
        """The live pressure array [Pa], layout ``[x, y]``."""
        return self._field.data

    def substeps(self, interval: float) -> int:
        """Number of Euler steps used for ``interval`` [s] at the current diffusivity."""
        return max(1, int(math.ceil(interval * self.pde.stiffness() / (2.0 * _EULER_SAFETY))))

    def advance(self, interval: float) -> np.ndarray:
        """Advance the pressure by ``interval`` [s]; returns the live pressure array."""
        if self.method == "exponential":
            self._stepper(self._field, self.time, self.time + interval)
            self.steps += 1
        else:
            n = self.substeps(interval)
            self._advance(self._field.data, self._buffer, n, interval / n)
            self.steps += n
        self.time += interval
        return self.pressure

    def set_channel_mask(self, mask: np.ndarray) -> None:
        """Replace the channel and hold the pressure at ``p_in`` inside it."""
        self.pde.set_channel_mask(mask, state=self._field)


def _make_euler(kernel):
    @nb.njit
    def advance(P, buf, n_steps, dt):
        nx, ny = P.shape
        for _ in range(n_steps):
            kernel(P, buf)
            for i in range(nx):
                for j in range(ny):
                    P[i, j] += dt * buf[i, j]

    return advance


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
    geometry : ImageGeometry
        Pixel geometry of the frames.
    times : numpy.ndarray (n_frames,)
        Frame times [s].
    channel_masks : numpy.ndarray of bool (n_frames, nx, ny)
        Channel on the grid.
    channel_masks_image : numpy.ndarray of bool (n_frames, rows, cols)
        Channel in pixels.
    pressure : numpy.ndarray (n_frames, nx, ny)
        Pore overpressure at each frame time, channel at ``p_in`` [Pa].
    velocity : numpy.ndarray (n_frames, 2, nx, ny)
        Bead velocity during the frame ending at each time [m/s] (NaN in the channel).
    displacement : numpy.ndarray (n_frames, 2, nx, ny)
        Total Lagrangian displacement of the beads that started at each cell centre [m].
    solid_fraction : numpy.ndarray (n_frames, nx, ny)
        Solid area fraction (0 in the channel).
    mobility : numpy.ndarray (n_frames,)
        ``λ = h²/μ_B`` of each frame [m²/(Pa s)].
    porosity, diffusivity, channel_area : numpy.ndarray (n_frames,)
        Porosity of eq:porosity, D of eq:diffconst [m²/s], channel area [m²].
    threshold : numpy.ndarray (nx, ny)
        Displacement threshold ``∇P_c`` [Pa/m].
    pattern : SpecklePattern
        The tracer beads at their reference (frame 0) positions [px].
    tracer_displacement : numpy.ndarray (n_frames, n_tracers, 2)
        Total Lagrangian displacement ``(u, v)`` of every tracer bead [px]; frame k
        draws tracer s at ``pattern.x[s] + u``, ``pattern.y[s] + v``.
    frames : numpy.ndarray or None
        The rendered frames (n_frames, rows, cols) when kept in memory.
    parameters : dict
        All run parameters.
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
    pressure: np.ndarray
    velocity: np.ndarray
    displacement: np.ndarray
    solid_fraction: np.ndarray
    mobility: np.ndarray
    porosity: np.ndarray
    diffusivity: np.ndarray
    channel_area: np.ndarray
    threshold: np.ndarray
    pattern: SpecklePattern | None = None
    tracer_displacement: np.ndarray | None = None
    frames: np.ndarray | None = None
    parameters: dict[str, Any] = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        """Number of frames, frame 0 included."""
        return int(self.times.size)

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
    eta: float = 2.0,
    growth_rate: float = 4.0,
    threshold_mean: float = _growth.DEFAULT_THRESHOLD_MEAN,
    threshold_width: float = _growth.DEFAULT_THRESHOLD_WIDTH,
    solid_fraction0: float = INITIAL_SOLID_FRACTION,
    gap: float = 1e-3,
    tracer_fraction: float = 0.1,
    noise: float = 0.01,
    blur: float = 0.0,
    bit_depth: int = 8,
    camera: Camera | None = None,
    seed: int = 0,
    pressure_method: str = "exponential",
    open_fraction: float = 0.2,
    write_frames: bool = True,
    keep_frames: bool = False,
    progress: bool = True,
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
        Pressure grid spacing [m] (coarse by default: 5 mm; the paper's grid is 2 mm).
    image_shape : (rows, cols), optional
        Frame size; the image spans the packing. Default: from ``pixel_size``.
    pixel_size : float, optional
        Camera scale [m/px] used when ``image_shape`` is not given; default the
        paper's 0.7 mm, i.e. 457 × 1000 px frames of the 0.70 × 0.32 m packing (the
        frames span the packing). With both given they must agree.
    frame_interval : float
        Time between frames [s] (paper: 1 ms).
    eta : float
        Dielectric breakdown exponent η (1: DLA-like, 2: the paper's moderate regime).
    growth_rate : float
        Mean number of grid cells the channel gains per frame.
    threshold_mean, threshold_width : float
        Mean and width of the flat distribution of ``∇P_c`` [Pa/m] (eq:DBM_1).
    solid_fraction0 : float
        Initial solid fraction ρ_s0.
    gap : float
        Cell gap h [m], for ``μ_B = h²/λ``.
    tracer_fraction : float
        Area fraction of black tracer beads.
    noise, blur : float
        Sensor noise (fraction of full scale) and optical blur [px] of the ideal
        camera used when ``camera`` is None.
    bit_depth : int
        Bits per pixel of the TIFF frames (ideal camera).
    camera : Camera, optional
        Light, optics and sensor (:class:`~pde_granular.virtual.camera.Camera`; its
        defaults are a realistic lab film). None: ``Camera.ideal(noise, blur,
        bit_depth)``, the renderer on which the 30 % rule is exact.
    seed : int
        Seed of every random choice (threshold disorder, growth, tracers, noise).
    pressure_method : {"exponential", "euler"}
        Time integrator of the pressure, see :class:`PressureStepper`.
    open_fraction : float
        Interface cells whose solid fraction the flow has lowered below this value
        open as channel in the next frame (their remaining beads are pushed into the
        packing like those of grown cells). Beads flowing away from the inlet wall
        would otherwise leave an almost empty "packing" behind; 0 disables it.
    write_frames : bool
        Write the TIFF frames (the truth file is always written).
    keep_frames : bool
        Also keep the rendered frames in memory (``VirtualExperiment.frames``).
    progress : bool
        Show a tqdm progress bar.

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
    check_positive("eta", eta)
    check_positive("growth_rate", growth_rate, allow_zero=True)
    open_fraction = check_positive("open_fraction", open_fraction, allow_zero=True)
    if open_fraction >= solid_fraction0:
        raise ValueError(
            f"`open_fraction` ({open_fraction}) must be below `solid_fraction0` "
            f"({solid_fraction0}), or every cell would open at once"
        )
    if pixel_size is None and image_shape is not None:
        pixel_size_cell = length / float(image_shape[1]) if len(image_shape) == 2 else 0.7e-3
    else:
        pixel_size_cell = pixel_size if pixel_size is not None else 0.7e-3
    cell = HeleShawCell(length=length, width=width, spacing=spacing, gap=gap,
                        pixel_size=pixel_size_cell)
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
    rng_threshold, rng_growth, rng_tracers, rng_noise = rng.spawn(4)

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
    threshold = _growth.threshold_field(shape, rng_threshold, mean=threshold_mean,
                                        width=threshold_width)
    porosity0 = 1.0 - solid_fraction0
    pde = PorePressurePDE(cell, p_in, diffusivity=None, porosity=porosity0)
    stepper = PressureStepper(pde, method=pressure_method)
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
        frame_interval=frame_interval, eta=eta, growth_rate=growth_rate,
        threshold_mean=threshold_mean, threshold_width=threshold_width,
        solid_fraction0=solid_fraction0, gap=gap, tracer_fraction=tracer_fraction,
        noise=noise, blur=blur, bit_depth=bit_depth, seed=seed,
        pressure_method=pressure_method, open_fraction=open_fraction,
    )
    coords = {
        "x": (cell.x, "m", "cell-centre position along the flow (x = 0 at the inlet)"),
        "y": (cell.y, "m", "cell-centre position across the flow"),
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
        model="thresholded dielectric breakdown growth (appendix A3), Bingham bead flow "
              "(eq:Bingham) scaled to conserve beads; sane, not calibrated",
        p_in_units="Pa", threshold_units="Pa m-1",
    )
    writer = FrameWriter(truth_path, coords, dict(TRUTH_VARIABLES), attrs)
    writer.write_static(threshold_gradient=threshold, tracer_col=pattern.x, tracer_row=pattern.y)

    times = np.arange(n_frames) * frame_interval
    masks = np.zeros((n_frames,) + shape, dtype=bool)
    masks_img = np.zeros((n_frames,) + geometry.shape, dtype=bool)
    pressure = np.zeros((n_frames,) + shape)
    velocity = np.zeros((n_frames, 2) + shape)
    displacement = np.zeros((n_frames, 2) + shape)
    solid = np.zeros((n_frames,) + shape)
    mobility = np.zeros(n_frames)
    porosity = np.zeros(n_frames)
    diffusivity = np.zeros(n_frames)
    area = np.zeros(n_frames)
    frames = np.zeros((n_frames,) + geometry.shape, dtype=camera.dtype) if keep_frames else None
    frame_paths: list[Path] = []
    tracer_disp = np.zeros((n_frames, len(pattern), 2))

    rho = np.full(shape, float(solid_fraction0))
    mask = np.zeros(shape, dtype=bool)
    exposure = camera.start(geometry.shape, n_frames, rng_noise)

    def record(k, vel, vel_img, inc_img):
        masks[k] = mask
        masks_img[k] = channel_mask_image(mask, geometry)
        pressure[k] = stepper.pressure
        velocity[k] = vel
        velocity[k][:, mask] = np.nan
        displacement[k, 0] = (gx - gx0).reshape(shape)
        displacement[k, 1] = (gy - gy0).reshape(shape)
        displacement[k][:, mask] = np.nan
        solid[k] = rho
        area[k] = np.count_nonzero(mask) * dx * dy
        porosity[k] = pde.porosity
        diffusivity[k] = pde.diffusivity_value
        # material now inside the channel has left the packing: no displacement truth
        pi, pj = geometry.cell_index(px, py)
        gone_px = mask[pi, pj].reshape(geometry.shape)
        tot_u = ((px - px0) / geometry.pixel_size_x).reshape(geometry.shape)
        tot_v = ((py - py0) / geometry.pixel_size_y).reshape(geometry.shape)
        tot_u[gone_px] = np.nan
        tot_v[gone_px] = np.nan
        lam = mobility[k]
        disp_px = np.stack([(tx - tx0) / geometry.pixel_size_x,
                            (ty - ty0) / geometry.pixel_size_y], axis=1)
        tracer_disp[k] = disp_px
        writer.append(
            times[k],
            channel_mask=masks[k].astype(np.int8), pressure=pressure[k],
            velocity_x=velocity[k, 0], velocity_y=velocity[k, 1],
            total_displacement_x=displacement[k, 0], total_displacement_y=displacement[k, 1],
            solid_fraction=rho, mobility=lam,
            bingham_viscosity=gap**2 / lam if lam > 0 else np.inf,
            channel_area=area[k], porosity=porosity[k], diffusivity=diffusivity[k],
            channel_mask_image=masks_img[k].astype(np.int8),
            displacement_x_image=inc_img[0], displacement_y_image=inc_img[1],
            total_displacement_x_image=tot_u, total_displacement_y_image=tot_v,
            tracer_displacement_x=disp_px[:, 0], tracer_displacement_y=disp_px[:, 1],
        )
        image = exposure.frame(k, pattern, disp_px, masks_img[k])
        if frames is not None:
            frames[k] = image
        if write_frames:
            frame_paths.append(write_tiff(frames_dir / f"frame_{k:0{digits}d}.tif", image))

    zero_img = np.zeros((2,) + geometry.shape)
    try:
        record(0, np.zeros((2,) + shape), zero_img, zero_img)
        bar = tqdm(total=n_frames - 1, desc="virtual experiment", unit="frame",
                   disable=not progress)
        for k in range(1, n_frames):
            old = mask
            p = stepper.advance(frame_interval)
            mask = _growth.growth_step(old, p, threshold, (dx, dy), p_in, rng_growth,
                                       rate=growth_rate, eta=eta)
            if open_fraction > 0:
                mask = mask | (_growth.interface_cells(old) & (rho < open_fraction))
            stepper.set_channel_mask(mask)
            if mask.any() and not mask.all():
                pde.set_porosity(porosity_from_channel_area(
                    np.count_nonzero(mask) * dx * dy, cell.area, solid_fraction0))
            grad = pressure_gradient_with_channel(stepper.pressure, mask, (dx, dy), p_in)
            direction = bingham_direction_field(grad[0], grad[1], threshold)
            step = compaction_step(rho, old, mask, direction, (dx, dy), frame_interval)
            rho = step.solid_fraction
            mobility[k] = step.mobility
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
            record(k, step.velocity, vel_img, inc_img)
            bar.update(1)
        bar.close()
        writer.set_attrs(
            pressure_steps=stepper.steps,
            final_channel_area=float(area[-1]),
            max_solid_fraction=float(solid.max()),
        )
    finally:
        writer.close()

    return VirtualExperiment(
        output_dir=output_dir, frames_dir=frames_dir, truth_path=truth_path,
        frame_paths=frame_paths, cell=cell, geometry=geometry, times=times,
        channel_masks=masks, channel_masks_image=masks_img, pressure=pressure,
        velocity=velocity, displacement=displacement, solid_fraction=solid,
        mobility=mobility, porosity=porosity, diffusivity=diffusivity,
        channel_area=area, threshold=threshold, pattern=pattern,
        tracer_displacement=tracer_disp, frames=frames, parameters=parameters,
    )


def load_virtual_experiment(output_dir: str | os.PathLike) -> VirtualExperiment:
    """Reopen a finished virtual experiment from its ``truth.nc`` and frames.

    A resumed run uses it instead of running the forward model again. The rendered
    frames are not loaded (``frames`` is None) and the speckle ``pattern`` is not
    restored (the truth file keeps the tracer positions only).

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
        data = {name: ds[name].values for name in ds.data_vars}
        times = ds["time"].values
    frame_paths = sorted(frames_dir.glob("frame_*.tif"))
    if len(frame_paths) != n_frames:
        raise ValueError(f"{frames_dir} holds {len(frame_paths)} of {n_frames} frames")
    parameters = {k: attrs[k] for k in (
        "p_in", "n_frames", "length", "width", "spacing", "image_rows", "image_cols",
        "pixel_size_x", "pixel_size_y", "frame_interval", "eta", "growth_rate",
        "threshold_mean", "threshold_width", "solid_fraction0", "gap", "tracer_fraction",
        "noise", "blur", "bit_depth", "seed", "pressure_method", "open_fraction")}
    cell = HeleShawCell(length=float(attrs["length"]), width=float(attrs["width"]),
                        spacing=float(attrs["spacing"]), gap=float(attrs["gap"]),
                        pixel_size=float(attrs["pixel_size_x"]))
    geometry = ImageGeometry(cell, (int(attrs["image_rows"]), int(attrs["image_cols"])))
    return VirtualExperiment(
        output_dir=output_dir, frames_dir=frames_dir, truth_path=truth_path,
        frame_paths=frame_paths, cell=cell, geometry=geometry, times=times,
        channel_masks=data["channel_mask"].astype(bool),
        channel_masks_image=data["channel_mask_image"].astype(bool),
        pressure=data["pressure"],
        velocity=np.stack([data["velocity_x"], data["velocity_y"]], axis=1),
        displacement=np.stack([data["total_displacement_x"], data["total_displacement_y"]], axis=1),
        solid_fraction=data["solid_fraction"], mobility=data["mobility"],
        porosity=data["porosity"], diffusivity=data["diffusivity"],
        channel_area=data["channel_area"], threshold=data["threshold_gradient"],
        tracer_displacement=np.stack([data["tracer_displacement_x"],
                                      data["tracer_displacement_y"]], axis=-1),
        parameters=parameters,
    )
