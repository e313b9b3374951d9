"""A realistic camera for the virtual experiment: what a lab film does to segmentation.

The ideal renderer of :mod:`~pde_granular.virtual.render` makes the paper's 30 % rule
exact by construction: tracers darken at most 60 % and the emptied channel is far
darker than anything in the packing. A film of the real experiment differs in ways
that each break that rule somewhere:

* the tracers are dyed black, as dark as the emptied channel, so wherever the channel
  crosses a tracer of frame 0 the brightness ratio stays near 1
  (``tracer_contrast``, ``max_darkening``);
* beads stay stuck to the glass inside the channel and leave bright specks in it
  (``stuck_fraction``);
* the lamp is not even: vignetting (darker corners) and a gradient along the cell
  (``vignetting``, ``gradient``);
* the light level flickers from frame to frame and drifts slowly (``flicker``,
  ``drift``);
* the sensor adds shot noise (``full_well``) and read noise (``read_noise``);
* the image is slightly out of focus (``blur``) and quantised (``bit_depth``).

A :class:`Camera` holds these levels; :meth:`Camera.start` fixes what stays the
same during one film (the illumination field, the stuck beads, the light level of
every frame) and returns an :class:`Exposure` that renders frame after frame.
``Camera.ideal(...)`` reproduces the ideal renderer exactly, random draws included.

Grey levels are fractions of full scale; lengths are in pixels.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy import ndimage

from ..validation import check_positive
from .speckle import SpecklePattern, render_speckles, speckle_pattern

__all__ = ["Camera", "Exposure"]

# spot radius [px] and brightness of the beads stuck to the glass inside the channel:
# single beads and small clusters, a little smaller than the tracer spots
_STUCK_SIGMA = (0.6, 1.2)
_STUCK_AMPLITUDE = (0.6, 1.0)
_BIT_DEPTHS = (8, 10, 12, 14, 16)


@dataclass(frozen=True)
class Camera:
    """Light, optics and sensor of the virtual camera.

    The defaults describe a lab film of the experiment (black tracers, 5 % stuck
    beads, 20 % vignetting, 10 % gradient, 2 % flicker and drift, about 1.5 % noise
    on the packing, 0.7 px blur, 8 bits); :meth:`ideal` is the project's earlier
    renderer, on which the 30 % rule is exact.

    Parameters
    ----------
    white : float
        Grey level of the white beads at the centre of the image (fraction of full
        scale).
    channel_level : float
        Grey level of the emptied channel (fraction of full scale).
    tracer_contrast : float
        Factor on the darkness of the tracer spots (1: the speckle pattern's own
        amplitudes, 0.5–0.9; larger values saturate the spots, as black dyed beads).
    max_darkening : float or None
        Largest relative darkening by tracers, ``I ≥ white (1 − max_darkening)``;
        None makes the darkest tracer as dark as the channel,
        ``1 − channel_level / white``.
    stuck_fraction : float
        Mean coverage of the channel by white beads stuck to the glass (the fraction
        of the channel's area they brighten to the packing's level).
    vignetting : float
        Relative loss of light in the image corners (0: none); falls off as the
        squared distance from the image centre.
    gradient : float
        Relative change of the light level from the inlet (col 0) to the outlet
        side: ``1 − gradient/2`` to ``1 + gradient/2``.
    flicker : float
        Standard deviation of the frame-to-frame relative light level.
    drift : float
        Relative change of the light level over the whole film (linear, random sign).
    read_noise : float
        Standard deviation of the read noise (fraction of full scale).
    full_well : float or None
        Photo-electrons at full scale, which sets the shot noise
        ``σ = sqrt(I / full_well)`` (None: no shot noise).
    blur : float
        Standard deviation of the Gaussian blur of the optics [px].
    bit_depth : int or None
        Stored bits per pixel: 8 (``uint8``), 10–16 (``uint16``), None keeps float64.
    """

    white: float = 0.85
    channel_level: float = 0.04
    tracer_contrast: float = 1.3
    max_darkening: float | None = None
    stuck_fraction: float = 0.05
    vignetting: float = 0.2
    gradient: float = 0.1
    flicker: float = 0.02
    drift: float = 0.02
    read_noise: float = 0.01
    full_well: float | None = 8000.0
    blur: float = 0.7
    bit_depth: int | None = 8

    def __post_init__(self) -> None:
        white = check_positive("white", self.white)
        level = check_positive("channel_level", self.channel_level, allow_zero=True)
        if white > 1 or level >= white:
            raise ValueError(
                f"camera levels must satisfy 0 <= channel_level < white <= 1, got "
                f"channel_level = {level}, white = {white}")
        check_positive("tracer_contrast", self.tracer_contrast)
        if self.max_darkening is not None:
            dark = check_positive("max_darkening", self.max_darkening)
            if dark >= 1:
                raise ValueError(f"`max_darkening` must be below 1, got {dark}")
        for name in ("stuck_fraction", "vignetting", "gradient", "flicker", "drift"):
            value = check_positive(name, getattr(self, name), allow_zero=True)
            if value >= 1:
                raise ValueError(f"camera `{name}` must be below 1 (a relative level), got {value}")
        check_positive("read_noise", self.read_noise, allow_zero=True)
        if self.full_well is not None:
            check_positive("full_well", self.full_well)
        check_positive("blur", self.blur, allow_zero=True)
        if self.bit_depth is not None and self.bit_depth not in _BIT_DEPTHS:
            raise ValueError(
                f"camera `bit_depth` must be one of {_BIT_DEPTHS} or None, got {self.bit_depth!r}")

    @classmethod
    def ideal(cls, noise: float = 0.0, blur: float = 0.0, bit_depth: int | None = 8) -> "Camera":
        """The ideal camera of the earlier renderer: grey tracers (at most 60 % darker),
        no stuck beads, even and steady light, additive Gaussian ``noise``."""
        return cls(tracer_contrast=1.0, max_darkening=0.6, stuck_fraction=0.0,
                   vignetting=0.0, gradient=0.0, flicker=0.0, drift=0.0,
                   read_noise=noise, full_well=None, blur=blur, bit_depth=bit_depth)

    def scaled(self, level: float) -> "Camera":
        """The same camera with every artefact scaled by ``level`` (0: none but black
        tracers, 1: this camera, 2: twice as bad): stuck beads, vignetting, gradient,
        flicker, drift, read noise, blur and the tracers' extra darkness scale
        linearly, the shot noise through ``full_well / level²``."""
        level = check_positive("level", level, allow_zero=True)

        def cap(value: float) -> float:
            return min(value * level, 0.95)

        full_well = None
        if self.full_well is not None and level > 0:
            full_well = self.full_well / level**2
        return Camera(
            white=self.white, channel_level=self.channel_level,
            tracer_contrast=1.0 + (self.tracer_contrast - 1.0) * level,
            max_darkening=self.max_darkening, stuck_fraction=cap(self.stuck_fraction),
            vignetting=cap(self.vignetting), gradient=cap(self.gradient),
            flicker=cap(self.flicker), drift=cap(self.drift),
            read_noise=self.read_noise * level, full_well=full_well,
            blur=self.blur * level, bit_depth=self.bit_depth)

    @property
    def darkening(self) -> float:
        """The largest relative darkening by a tracer actually used."""
        if self.max_darkening is not None:
            return float(self.max_darkening)
        return 1.0 - self.channel_level / self.white

    @property
    def dtype(self) -> np.dtype:
        """Pixel type of the frames."""
        if self.bit_depth is None:
            return np.dtype(np.float64)
        return np.dtype(np.uint8 if self.bit_depth == 8 else np.uint16)

    def as_attrs(self, prefix: str = "camera_") -> dict[str, float | int | str]:
        """The levels as flat NetCDF attributes (None written as the string 'none')."""
        return {prefix + k: ("none" if v is None else v) for k, v in asdict(self).items()}

    def start(self, shape: tuple[int, int], n_frames: int,
              rng: np.random.Generator | None = None) -> "Exposure":
        """Fix what stays the same during one film of ``n_frames`` frames of ``shape``.

        The random draws happen in a fixed order (stuck beads, drift sign, flicker,
        then the sensor noise of each frame as it is rendered), so that an ideal
        camera draws exactly what the earlier renderer drew.
        """
        rows, cols = (int(s) for s in shape)
        n_frames = int(n_frames)
        needs_rng = (self.stuck_fraction > 0 or self.drift > 0 or self.flicker > 0
                     or self.read_noise > 0 or self.full_well is not None)
        if needs_rng and not isinstance(rng, np.random.Generator):
            raise TypeError("`rng` must be a numpy.random.Generator for a camera with noise, "
                            "flicker, drift or stuck beads")
        stuck = None
        if self.stuck_fraction > 0:
            # a spot A exp(-r²/2σ²) holds A 2πσ² px of coverage: the density that
            # makes the mean coverage of the glass equal to `stuck_fraction`
            lo, hi = _STUCK_SIGMA
            mean_sigma2 = (hi**3 - lo**3) / (3 * (hi - lo))
            per_bead = 2 * np.pi * mean_sigma2 * 0.5 * sum(_STUCK_AMPLITUDE)
            beads = speckle_pattern((rows, cols), density=self.stuck_fraction / per_bead,
                                    sigma=_STUCK_SIGMA, amplitude=_STUCK_AMPLITUDE, margin=0.0,
                                    seed=rng)
            # the pattern's centres are at integer-centred px coordinates
            beads = SpecklePattern(beads.x - 0.5, beads.y - 0.5, beads.sigma, beads.amplitude)
            stuck = np.minimum(render_speckles(beads, (rows, cols), background=0.0), 1.0)
        gain = np.ones(n_frames)
        if self.drift > 0:
            sign = 1.0 if rng.random() < 0.5 else -1.0
            gain *= 1.0 + sign * self.drift * np.linspace(0.0, 1.0, n_frames)
        if self.flicker > 0:
            gain *= 1.0 + self.flicker * rng.standard_normal(n_frames)
        light = None
        if self.vignetting > 0 or self.gradient > 0:
            u = (np.arange(cols) + 0.5) / cols - 0.5
            v = (np.arange(rows) + 0.5) / rows - 0.5
            r2 = (u[None, :] ** 2 + v[:, None] ** 2) / 0.5  # 1 in the corners
            light = (1.0 - self.vignetting * r2) * (1.0 + self.gradient * u[None, :])
        return Exposure(self, (rows, cols), gain, light, stuck, rng)


class Exposure:
    """One film of a :class:`Camera`: fixed light field and stuck beads, frame gains.

    Attributes
    ----------
    camera : Camera
    shape : (rows, cols)
    gain : numpy.ndarray (n_frames,)
        Relative light level of every frame (flicker and drift).
    light : numpy.ndarray (rows, cols) or None
        Relative illumination (vignetting and gradient); None for an even lamp.
    stuck : numpy.ndarray (rows, cols) or None
        Coverage of the glass by stuck beads, 0–1; seen only inside the channel.
    """

    def __init__(self, camera: Camera, shape: tuple[int, int], gain: np.ndarray,
                 light: np.ndarray | None, stuck: np.ndarray | None,
                 rng: np.random.Generator | None):
        self.camera = camera
        self.shape = shape
        self.gain = gain
        self.light = light
        self.stuck = stuck
        self._rng = rng

    def frame(self, k: int, pattern: SpecklePattern, displacement=None,
              channel_image=None) -> np.ndarray:
        """Frame ``k``: the tracers of ``pattern`` moved by ``displacement`` [px]
        (``(u, v)`` or one row per tracer) and the channel where ``channel_image``
        is True.

        Returns
        -------
        numpy.ndarray of ``camera.dtype``, shape ``shape``
        """
        cam = self.camera
        k = int(k)
        if not 0 <= k < self.gain.size:
            raise IndexError(f"frame {k} is outside this film of {self.gain.size} frames")
        spots = render_speckles(pattern, self.shape, displacement, background=0.0)
        if cam.tracer_contrast != 1.0:
            spots *= cam.tracer_contrast
        image = cam.white * (1.0 - np.minimum(spots, cam.darkening))
        if channel_image is not None:
            ch = np.asarray(channel_image)
            if ch.dtype != np.bool_ or ch.shape != self.shape:
                raise ValueError(f"`channel_image` must be a boolean image of shape "
                                 f"{self.shape}, got {ch.dtype} {ch.shape}")
            if self.stuck is None:
                image[ch] = cam.channel_level
            else:
                image[ch] = cam.channel_level + (cam.white - cam.channel_level) * self.stuck[ch]
        if self.light is not None:
            image *= self.light
        if self.gain[k] != 1.0:
            image *= self.gain[k]
        if cam.blur > 0:
            image = ndimage.gaussian_filter(image, cam.blur, mode="nearest")
        if cam.full_well is not None:
            sigma = np.sqrt(cam.read_noise**2 + np.maximum(image, 0.0) / cam.full_well)
            image = image + sigma * self._rng.standard_normal(image.shape)
        elif cam.read_noise > 0:
            image = image + self._rng.normal(0.0, cam.read_noise, image.shape)
        if cam.bit_depth is None:
            return image
        full = 2**cam.bit_depth - 1
        counts = np.rint(np.clip(image, 0.0, 1.0) * full)
        return counts.astype(cam.dtype)

    def fields(self) -> dict[str, np.ndarray]:
        """The fixed parts of the film, for a truth file: ``light`` and ``stuck``."""
        out = {}
        if self.light is not None:
            out["light"] = self.light
        if self.stuck is not None:
            out["stuck"] = self.stuck
        return out

