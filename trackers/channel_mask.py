"""Inject the air channel seen in the images into a running pressure simulation."""

from __future__ import annotations


import numpy as np
from pde.trackers.base import InfoDict, TrackerBase

from pde_granular.validation import check_positive
from pde_granular.material import INITIAL_SOLID_FRACTION, porosity_from_channel_area

from ._base import check_frame_interval_fits, frame_index

__all__ = ["ChannelMaskTracker", "masks_on_grid"]

_SOURCES = ("masks", "mask_images", "frames")


def masks_on_grid(masks, cell, *, source: str = "masks", threshold: float = 0.3) -> np.ndarray:
    """Convert channel masks, mask images or raw grey frames to boolean grid masks.

    The layout is never guessed from a shape: ``source`` says what ``masks`` holds.

    Parameters
    ----------
    masks : array_like, shape (n_frames, ...)
        ``source="masks"``: boolean masks in the grid layout ``[x, y]`` (py-pde data)
        with the grid's shape. ``source="mask_images"``: boolean camera images
        ``[row, col] = [y, x]`` spanning the packing at the cell's ``pixel_size``
        (within a pixel of rounding), mapped by
        :meth:`HeleShawCell.mask_from_image`. ``source="frames"``: grey camera frames
        of that size; a pixel is channel where it is below ``threshold`` times its
        value in the first frame (the paper's 30 % rule).
    cell : HeleShawCell
        Geometry that defines the grid.
    source : {"masks", "mask_images", "frames"}
        What ``masks`` holds.
    threshold : float
        Segmentation threshold for ``source="frames"``.

    Returns
    -------
    numpy.ndarray of bool, shape (n_frames, nx, ny)
    """
    if source not in _SOURCES:
        raise ValueError(f"`source` must be one of {_SOURCES}, got {source!r}")
    if source == "frames":
        from .segmentation import segment_channel

        frames = [np.asarray(f) for f in masks]
        if not frames:
            raise ValueError("`masks_or_frames` is empty: give at least one frame")
        cell.check_image_shape(frames[0].shape, "frame 0")
        images = [segment_channel(f, frames[0], threshold=threshold) for f in frames]
    else:
        images = [np.asarray(m) for m in masks]
        if not images:
            raise ValueError("`masks_or_frames` is empty: give at least one mask")
    out = np.empty((len(images),) + cell.shape, dtype=bool)
    for k, img in enumerate(images):
        if img.dtype != np.bool_:
            raise TypeError(
                f"mask {k} has dtype {img.dtype}, but channel masks must be boolean "
                "(True = channel); for grey camera frames pass source='frames'"
            )
        if img.ndim != 2:
            raise ValueError(f"mask {k} must be 2-D, got shape {img.shape}")
        if source == "masks":
            if img.shape != cell.shape:
                raise ValueError(
                    f"mask {k} has shape {img.shape} but the grid is {cell.shape} "
                    "(layout [x, y]); for camera images [row, col] pass source='mask_images'")
            out[k] = img
        else:
            cell.check_image_shape(img.shape, f"mask image {k}")
            out[k] = cell.mask_from_image(img)
    return out


class ChannelMaskTracker(TrackerBase):
    """Hold the pressure at ``p_in`` inside the channel of frame k from t = k·Δt_frame.

    This is the first tracker of a run: at every frame time it replaces the mask of
    the :class:`~pde_granular.PorePressurePDE` (in place, no recompilation), writes
    ``p_in`` into the newly covered cells of the live state, and optionally updates
    the porosity and diffusivity from the channel area (eq:porosity, eq:diffconst).

    Parameters
    ----------
    masks_or_frames : array_like
        Channel masks or grey frames, see :func:`masks_on_grid`.
    frame_interval : float
        Time between frames [s] (1 ms in the paper).
    pde : PorePressurePDE
        The equation whose mask is driven.
    source : {"masks", "mask_images", "frames"}
        What ``masks_or_frames`` holds: grid masks ``[x, y]``, boolean camera images
        ``[row, col]`` or grey frames (see :func:`masks_on_grid`).
    threshold : float
        Segmentation threshold for grey frames.
    update_porosity : bool
        Let the porosity (and with it D) follow the channel area of each frame.
    solid_fraction0 : float
        Initial solid fraction ρ_s0 of eq:porosity.
    hold_last : bool
        After the last frame keep its mask (True) or raise an error (False).
    edge_fractions : array_like, shape (n_frames, 4, nx, ny), optional
        Where the channel edge lies between each free cell centre and its channel
        neighbours, per frame (eq:channeledge, e.g. from
        :func:`pde_granular.operators.channel_edge_fractions` on the image masks).
        None: on the channel cells' faces.
    """


    def __init__(
        self,
        masks_or_frames=None,
        frame_interval: float = 1e-3,
        *,
        pde=None,
        source: str = "masks",
        threshold: float = 0.3,
        update_porosity: bool = False,
        solid_fraction0: float = INITIAL_SOLID_FRACTION,
        hold_last: bool = False,
        edge_fractions=None,
    ):
        self.frame_interval = check_positive("frame_interval", frame_interval)
        super().__init__(interrupts=self.frame_interval)
        self.pde = pde
        self.source = source
        self.threshold = threshold
        self.update_porosity = bool(update_porosity)
        self.solid_fraction0 = solid_fraction0
        self.hold_last = bool(hold_last)
        self.edge_fractions = None if edge_fractions is None else np.asarray(edge_fractions, float)
        self._raw = masks_or_frames
        self.masks: np.ndarray | None = None
        if pde is not None and masks_or_frames is not None:
            self.masks = masks_on_grid(masks_or_frames, pde.cell, source=source, threshold=threshold)
        self.porosities: list[float] = []
        self._info: InfoDict | None = None
        self._checked_dt = False

    @property
    def n_frames(self) -> int:
        """Number of frames available."""
        return 0 if self.masks is None else len(self.masks)

    def initialize(self, field, info: InfoDict | None = None) -> float:
        if self.pde is None:
            raise ValueError("ChannelMaskTracker needs the PorePressurePDE: pass `pde=`")
        if self._raw is None:
            raise ValueError("ChannelMaskTracker needs masks or frames: pass `masks_or_frames`")
        if self.masks is None:
            self.masks = masks_on_grid(
                self._raw, self.pde.cell, source=self.source, threshold=self.threshold
            )
        self._info = info
        controller = (info or {}).get("controller", {})
        t_end = controller.get("t_end")
        if t_end is not None and not self.hold_last:
            last = (self.n_frames - 1) * self.frame_interval
            # the last mask is in force until one frame interval after it started
            if t_end > last + self.frame_interval * (1 + 1e-9):
                raise ValueError(
                    f"the simulation runs to t = {t_end} s but the {self.n_frames} masks "
                    f"cover only {self.n_frames * self.frame_interval:.6g} s; shorten "
                    "t_range, give more masks, or set hold_last=True"
                )
        return super().initialize(field, info)

    def mask_at(self, k: int) -> np.ndarray:
        """Grid mask in force during frame k."""
        assert self.masks is not None
        if k >= self.n_frames:
            if not self.hold_last:
                raise IndexError(f"frame {k} requested but only {self.n_frames} masks exist")
            k = self.n_frames - 1
        return self.masks[k]

    def handle(self, field, t: float) -> None:
        if not self._checked_dt:
            check_frame_interval_fits(self.frame_interval, self._info)
            self._checked_dt = True
        k = frame_index(t, self.frame_interval)
        if k == self.n_frames and not self.hold_last:
            # the end of the last frame: the run stops here, nothing to inject
            return
        mask = self.mask_at(k)
        edges = None
        if self.edge_fractions is not None:
            edges = self.edge_fractions[min(k, len(self.edge_fractions) - 1)]
        self.pde.set_channel_mask(mask, state=field, edge_fractions=edges)
        if self.update_porosity:
            cell = self.pde.cell
            area = float(mask.sum()) * cell.cell_area
            phi = porosity_from_channel_area(area, cell.area, self.solid_fraction0)
            self.pde.set_porosity(phi)
            self.porosities.append(phi)
