"""Channel segmentation: air channels are dark where the packing used to be bright.

The paper's rule: a pixel belongs to the channel when its grey value has fallen below
``threshold`` times its value in the first frame (30 %). The per-pixel ratio cancels
the uneven illumination and the bead colour of the initial packing. On a film of the
real experiment the bare ratio fails in five places, which the defaults of
:func:`segment_channel` handle:

* the light level flickers and drifts: every frame is divided by its light level
  relative to frame 0, the median ratio over the white packing (``normalise``);
* the emptied channel is not black (light passes the empty gap): the ratio is
  measured from the channel's own grey level ``D``, measured on the film, so that the
  rule reads ``frame − D < threshold (frame_0 − D)`` (``normalise``); with ``D = 0``
  it is the paper's;
* the tracers are dyed black, as dark as the emptied channel: a pixel of frame 0
  within a few noise levels of ``D`` says nothing by its ratio, and where it is dark
  now it takes the side of the nearest pixel that does (``tracers``); darker tracer
  pixels that still tell get a cut at least three noise levels above ``D``;
* blur brightens the channel's edge pixels above the 30 % line: from the pixels below
  it (the paper's rule) the channel grows through the connected pixels below
  ``edge_threshold`` (hysteresis, 55 %: the middle between channel and packing, a
  little towards the packing since the edge pixels beside a one-cell-wide finger
  get light from both sides);
* beads stuck to the glass inside the channel leave bright specks in it: enclosed
  holes up to the bead scale are filled (``hole_size``); tracers that moved a pixel
  or two darken pixels that were white in frame 0: small isolated specks are removed
  (``min_size``).

``PAPER_RULE`` holds the options that switch all of this off:
``segment_channel(frame, initial, **PAPER_RULE)`` is the paper's bare rule.

:func:`segment_channels` segments a whole film and also uses what a film tells: the
channel only grows (a pixel seen open stays open unless it is seen filled again for
``refill_frames`` frames in a row), a single frame's noise is outvoted by its
neighbours in time, a pixel opens abruptly while a tracer pushed onto a pixel white
in frame 0 darkens it gradually (``onset``), and the channel is connected to the
inlet face (image column 0, x = 0), along which a gap of a bead spot between open
pixels is a stuck bead.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy import ndimage

from pde_granular.validation import check_positive

__all__ = ["PAPER_RULE", "channel_area", "segment_channel", "segment_channels"]

#: the options of :func:`segment_channel` that make it the paper's bare per-pixel rule
#: ``frame < threshold · initial_frame``
PAPER_RULE: dict[str, Any] = {"normalise": False, "tracers": False, "hole_size": 0,
                              "min_size": 0, "edge_threshold": None}

# Without the channel's grey level (normalise=False), a pixel whose first-frame value
# is below this fraction of the local packing brightness is a tracer of frame 0: the
# emptied channel can darken it by less than the 30 % rule needs.
_TRACER_LEVEL = 0.2
# smoothing [px] of frame 0 that gives the local packing brightness (vignetting scale)
_LIGHT_SCALE = 10.0
# a pixel of frame 0 at this fraction of the local packing brightness or above is
# white packing: it measures the light level, the noise and the channel's grey level
_WHITE_LEVEL = 0.8
# noise levels between the channel's grey level and the cut (one-sided 0.13 %)
_NOISE_MARGIN = 3.0
# pixels of sure channel needed to measure the channel's grey level
_LEVEL_PIXELS = 10


def _border_labels(labels: np.ndarray) -> np.ndarray:
    """Labels that touch the image border (open to the outside, not holes)."""
    return np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))


def _as_image(value, name: str) -> np.ndarray:
    arr = np.asarray(value)
    if arr.ndim != 2:
        raise ValueError(f"`{name}` must be a 2-D image [row, col], got shape {arr.shape}")
    if arr.dtype == np.bool_ or not np.issubdtype(arr.dtype, np.number) or np.iscomplexobj(arr):
        raise TypeError(f"`{name}` must be a real numeric grey-value image, got dtype {arr.dtype}")
    out = arr.astype(np.float64)
    if not np.all(np.isfinite(out)):
        raise ValueError(
            f"`{name}` contains {int(np.count_nonzero(~np.isfinite(out)))} NaN or "
            "infinite pixels"
        )
    return out


def _disk(radius: float) -> np.ndarray:
    r = max(int(math.floor(radius)), 0)
    y, x = np.mgrid[-r:r + 1, -r:r + 1]
    return x * x + y * y <= radius * radius + 1e-9


def _check_size(name: str, value: Any) -> int:
    size = int(value)
    if size < 0 or size != value:
        raise ValueError(f"`{name}` must be a non-negative integer [px], got {value!r}")
    return size


class _Reference:
    """What frame 0 tells once for all frames: its grey values, the white level of the
    packing around each pixel, where a pixel's own ratio is informative, and the
    channel's grey level as the film shows it."""

    def __init__(self, initial_frame, threshold: float, bead_size: float, tracers: bool,
                 allow_dark: bool, edge_threshold: float | None = 0.55, min_size: int = 0):
        ref = _as_image(initial_frame, "initial_frame")
        self.ref = ref
        self.shape = ref.shape
        self.dtype = np.asarray(initial_frame).dtype
        self.threshold = threshold
        self.edge = None if edge_threshold is None else max(edge_threshold, threshold)
        self.bead_size = bead_size
        self.min_size = min_size
        bad = ref <= 0
        if bad.any() and not allow_dark:
            raise ValueError(
                f"`initial_frame` has {int(np.count_nonzero(bad))} pixels <= 0, where the "
                "brightness ratio is meaningless; subtract a smaller dark level or mask "
                "those pixels first (or keep the default tracers=True, which treats them "
                "as tracers of frame 0)"
            )
        self.safe = np.where(bad, 1.0, ref)
        self.bad = bad
        self.light = _white_level(self.safe, bad)
        self.tracers = tracers
        # pixels clearly darker than the white packing around them in frame 0: tracers
        self.dark0 = bad | (ref < _TRACER_LEVEL * self.light)
        self.white0 = ~bad & (ref >= _WHITE_LEVEL * self.light)
        # the channel's grey level over the white level, as last measured in the film
        self.channel_level: float | None = None
        self.channel_noise = 0.0

    def check(self, frame) -> np.ndarray:
        return _frame_like(frame, self.shape, self.dtype)

    def _gain(self, ratio: np.ndarray) -> float:
        """The packing's light level relative to frame 0: the median ratio over the
        white packing, channel pixels (far below half) left out."""
        packing = ratio[self.white0 & (ratio > 0.5)]
        return float(np.median(packing)) if packing.size else 1.0

    def _level(self, cur: np.ndarray, ratio: np.ndarray, gain: float) -> tuple[float, float]:
        """The emptied channel's grey level over the packing's white level, and the
        noise there [grey value], measured on the pixels that were white in frame 0 and
        are clearly channel now (away from the channel's edge, which the blur
        brightens); robust to stuck beads (medians). The film's last measurement when
        this frame has too few such pixels; before any, 0 and 0 (the paper's black
        channel)."""
        # the image border is no edge: the inlet face is channel from its first column
        sure = ndimage.binary_erosion(self.white0 & (ratio < self.threshold), border_value=1)
        if np.count_nonzero(sure) >= _LEVEL_PIXELS:
            expected = gain * self.light[sure]
            level = float(np.median(cur[sure] / expected))
            deviation = cur[sure] - level * expected
            self.channel_level = level
            self.channel_noise = float(1.4826 * np.median(np.abs(deviation)))
        if self.channel_level is None:
            return 0.0, 0.0
        return self.channel_level, self.channel_noise

    def evidence(self, cur: np.ndarray, normalise: bool) -> np.ndarray:
        """The rule where a pixel's ratio is informative, its neighbours elsewhere.

        With ``normalise`` the rule is the paper's ratio measured from the channel's
        own grey level ``D`` instead of from black: channel where
        ``frame - D < threshold (gain frame_0 - D)``. A tracer of frame 0 whose grey
        value lies within a few noise levels of ``D`` tells nothing by its ratio.
        """
        ratio = cur / self.safe
        gain, dark, noise = 1.0, np.zeros(self.shape), 0.0
        if normalise:
            gain = self._gain(ratio)
            ratio = ratio / gain
            level, noise = self._level(cur, ratio, gain)
            dark = level * gain * self.light
        span = gain * self.safe - dark
        if self.tracers and normalise:
            # informative: the channel and this pixel's frame-0 value lie more than
            # 2 x 3 noise levels apart; the cut is at least 3 noise levels above D
            known = ~self.bad & (span > 2 * _NOISE_MARGIN * noise) & (span > 0)
            cut = np.maximum(self.threshold, _NOISE_MARGIN * noise / np.where(known, span, 1.0))
        elif self.tracers:
            known = ~self.dark0
            cut = np.full(self.shape, self.threshold)
        else:
            known = ~self.bad
            cut = np.full(self.shape, self.threshold)
        excess = cur - dark
        mask = known & (excess < cut * span)
        if self.edge is not None and mask.any():
            # blur moves the 30 % line into the channel by about 0.6 σ: the channel
            # grows from the sure pixels through the connected ones below the edge
            # cut (hysteresis); a moved tracer beside the channel can join it, but
            # only through pixels darker than the middle
            weak = known & (excess < np.maximum(cut, self.edge) * span)
            # the channel grows from pieces larger than a speck: a tracer moved
            # within the packing must stay a speck, which the cleaning removes
            seeds = _without_specks(mask, self.min_size)
            grown = ndimage.binary_propagation(seeds, mask=weak | seeds)
            mask = mask | grown
        if self.tracers and mask.any() and not known.all():
            # a tracer of frame 0 that is dark now is under the channel or still in
            # the packing: it takes the side of the nearest informative pixel, so one
            # at the channel's edge is shared along the edge. A tracer of frame 0 that
            # is bright now has moved away: packing.
            white = gain * self.light - dark
            ambiguous = ~known & (excess < self.threshold * white)
            if ambiguous.any():
                _, (ri, ci) = ndimage.distance_transform_edt(ambiguous, return_indices=True)
                mask = np.where(ambiguous, mask[ri, ci], mask)
        return mask


def _white_level(ref: np.ndarray, bad: np.ndarray) -> np.ndarray:
    """The white packing's grey level around every pixel of frame 0: frame 0 smoothed
    at the lamp's scale over its white pixels only (normalised convolution), so that
    the tracers do not pull it down."""
    weight = (~bad).astype(float)
    light = ref
    for _ in range(2):
        num = ndimage.gaussian_filter(ref * weight, _LIGHT_SCALE, mode="nearest")
        den = ndimage.gaussian_filter(weight, _LIGHT_SCALE, mode="nearest")
        light = num / np.maximum(den, 1e-12)
        # the next pass leaves out what is darker than the packing around it
        weight = (~bad & (ref >= _WHITE_LEVEL * light)).astype(float)
        if not weight.any():
            break
    return np.maximum(light, 1e-12)


def _connected_to_inlet(mask: np.ndarray, bridge: float,
                        accepted: np.ndarray | None = None) -> np.ndarray:
    """The parts of ``mask`` connected to image column 0 (or overlapping ``accepted``),
    across gaps up to ``2 bridge`` px."""
    if not mask.any():
        return mask
    joined = ndimage.binary_closing(mask, structure=_disk(bridge)) | mask if bridge >= 1 else mask
    labels, n = ndimage.label(joined, structure=np.ones((3, 3), dtype=bool))
    if n == 0:
        return mask
    keep = np.zeros(n + 1, dtype=bool)
    keep[np.unique(labels[:, 0])] = True
    if accepted is not None and accepted.any():
        keep[np.unique(labels[accepted])] = True
    keep[0] = False
    return mask & keep[labels]


def _without_specks(mask: np.ndarray, min_size: int) -> np.ndarray:
    """``mask`` without its 8-connected pieces of fewer than ``min_size`` pixels that
    do not touch the inlet column."""
    if min_size <= 1 or not mask.any():
        return mask
    labels, n = ndimage.label(mask, structure=np.ones((3, 3), dtype=bool))
    counts = np.bincount(labels.ravel(), minlength=n + 1)
    keep = counts >= min_size
    # a piece at the inlet face is a channel being born, however small
    keep[np.unique(labels[:, 0])] = True
    keep[0] = False
    return keep[labels]


def _clean(mask: np.ndarray, hole_size: int, min_size: int, inlet_connected: bool,
           bridge: float) -> np.ndarray:
    """Specks removed, small holes filled, optionally only what reaches the inlet."""
    mask = _without_specks(mask, min_size)
    if inlet_connected:
        mask = _connected_to_inlet(mask, bridge)
    if hole_size > 0 and mask.any():
        # holes are packing pixels not connected to the image border through packing;
        # 4-connected packing, since the channel is 8-connected
        holes = ~mask
        labels, n = ndimage.label(holes)
        if n:
            counts = np.bincount(labels.ravel(), minlength=n + 1)
            fill = counts <= hole_size
            fill[_border_labels(labels)] = False
            fill[0] = False
            mask = mask | fill[labels]
    return mask


def _defaults(bead_size: float, hole_size, min_size) -> tuple[float, int, int]:
    bead = check_positive("bead_size", bead_size)
    # a bead-scale spot: the disk of radius bead_size + 1/2 px
    spot = int(math.ceil(math.pi * (bead + 0.5) ** 2))
    holes = spot if hole_size is None else _check_size("hole_size", hole_size)
    specks = spot if min_size is None else _check_size("min_size", min_size)
    return bead, holes, specks


def _check_edge(edge_threshold: float | None) -> float | None:
    if edge_threshold is None:
        return None
    edge = check_positive("edge_threshold", edge_threshold)
    if edge >= 1:
        raise ValueError(f"`edge_threshold` must lie in (0, 1) or be None, got {edge}")
    return edge


def _check_threshold(threshold: float) -> float:
    thr = check_positive("threshold", threshold)
    if thr >= 1:
        raise ValueError(f"`threshold` must lie in (0, 1), got {thr}")
    return thr


def segment_channel(
    frame,
    initial_frame,
    threshold: float = 0.3,
    *,
    normalise: bool = True,
    tracers: bool = True,
    hole_size: int | None = None,
    min_size: int | None = None,
    inlet_connected: bool = False,
    bead_size: float = 2.0,
    edge_threshold: float | None = 0.55,
) -> np.ndarray:
    """Binary channel image by the paper's rule ``frame < threshold · initial_frame``,
    made robust to the artefacts of a real film.

    With ``**PAPER_RULE`` (``normalise=False, tracers=False, hole_size=0,
    min_size=0, edge_threshold=None``) this is the bare per-pixel rule of the paper.

    Parameters
    ----------
    frame, initial_frame : array_like (rows, cols)
        Current and first grey-value images ``[row, col] = [y, x]``, same shape and
        dtype; the inlet is image column 0.
    threshold : float
        Fraction of the initial brightness (above the channel's grey level) below
        which a pixel counts as channel.
    normalise : bool
        Divide the ratio by the frame's light level relative to frame 0 (the median
        ratio over the white packing), which removes flicker and drift, and measure
        it from the emptied channel's grey level ``D`` (the median over the pixels
        clearly channel, relative to the local white level; 0 while the frame shows
        none): channel where ``frame − D < threshold (gain · frame_0 − D)``.
    tracers : bool
        Pixels of frame 0 within ``2 × 3`` noise levels of ``D`` (black tracers, as
        dark as the channel; the noise measured in the channel) say nothing by their
        ratio: where they are dark now they take the side of the nearest pixel that
        does, where they are bright now (the tracer has moved away) they are packing.
        Tracer pixels further from ``D`` are cut at least 3 noise levels above it.
        Pixels <= 0 in frame 0 count as tracers; without this option they are an
        error. Without ``normalise``: pixels below 20 % of the local white level.
    hole_size : int, optional
        Fill enclosed holes of at most this many pixels (beads stuck to the glass in
        the channel). Default: a disk of radius ``bead_size + 1/2`` px; 0: none.
    min_size : int, optional
        Remove channel pieces (8-connected) smaller than this many pixels that do not
        touch the inlet column. Default: as ``hole_size``; 0: none.
    inlet_connected : bool
        Keep only channel connected to the inlet, image column 0 (x = 0), across gaps
        of up to ``2 bead_size`` px.
    bead_size : float
        Radius of a tracer or stuck-bead spot in the image [px].
    edge_threshold : float or None
        Hysteresis: blur brightens the channel's edge pixels above the ``threshold``
        line; the channel grows from the pixels below ``threshold`` through the
        connected pixels below this fraction (measured as ``threshold``; 0.5 is the
        middle between channel and packing). None: off.

    Returns
    -------
    ndarray of bool (rows, cols)

    Examples
    --------
    >>> initial = np.full((4, 6), 200.0)            # the packing before injection
    >>> frame = initial.copy()
    >>> frame[1:3, :3] = 40.0                       # a channel from the inlet, 20 % as bright
    >>> segment_channel(frame, initial).astype(int)
    array([[0, 0, 0, 0, 0, 0],
           [1, 1, 1, 0, 0, 0],
           [1, 1, 1, 0, 0, 0],
           [0, 0, 0, 0, 0, 0]])
    """
    thr = _check_threshold(threshold)
    bead, holes, specks = _defaults(bead_size, hole_size, min_size)
    first = np.asarray(initial_frame)
    cur = _frame_like(frame, first.shape, first.dtype)
    reference = _Reference(first, thr, bead, tracers, allow_dark=tracers,
                           edge_threshold=_check_edge(edge_threshold), min_size=specks)
    mask = reference.evidence(cur, normalise)
    return _clean(mask, holes, specks, inlet_connected, bead)


def _frame_like(frame, shape, dtype) -> np.ndarray:
    """``frame`` as a float image, refused unless it has the initial frame's shape and dtype."""
    f1 = np.asarray(frame)
    if f1.shape != shape:
        raise ValueError(f"`frame` and `initial_frame` must have the same shape, got "
                         f"{f1.shape} and {shape}")
    if f1.dtype != dtype:
        raise TypeError(f"`frame` and `initial_frame` must have the same dtype, got "
                        f"{f1.dtype} and {dtype}")
    return _as_image(f1, "frame")


def _frame_getter(frames) -> tuple[int, Any]:
    if hasattr(frames, "raw") and hasattr(frames, "__len__"):
        # a FrameSource: compare the stored values, as a camera wrote them
        return len(frames), frames.raw
    if isinstance(frames, np.ndarray):
        if frames.ndim != 3:
            raise ValueError(f"`frames` must be 3-D [frame, row, col], got shape {frames.shape}")
        return frames.shape[0], frames.__getitem__
    seq = list(frames)
    return len(seq), seq.__getitem__


def segment_channels(
    frames,
    threshold: float = 0.3,
    *,
    n_frames: int | None = None,
    window: int = 3,
    refill_frames: int = 5,
    inlet_connected: bool = True,
    normalise: bool = True,
    tracers: bool = True,
    hole_size: int | None = None,
    min_size: int | None = None,
    bead_size: float = 2.0,
    bridge: float | None = None,
    edge_threshold: float | None = 0.55,
    onset: bool = True,
    progress: bool = False,
) -> np.ndarray:
    """The channel of every frame of a film, ``[frame, row, col]`` booleans.

    Each frame is segmented against frame 0 as by :func:`segment_channel` (same
    options), then the film is made consistent in time:

    1. a majority vote over ``window`` consecutive frames centred on each frame
       outvotes one frame's noise or flicker (a pixel that opens at frame k is
       still open from frame k on);
    2. the channel only grows: a pixel once open stays open unless the vote finds it
       filled in ``refill_frames`` consecutive frames (refilling is rare but real);
    3. a pixel opens abruptly, a moved tracer darkens it gradually: a pixel that
       turns channel but was not white packing shortly before (``window // 2 + 1``
       frames before it turned, below 80 % of the local white level) and has not
       fallen by the rule since tells nothing by its onset and takes the side of the
       nearest pixel that does (open, or packing) (``onset``);
    4. the channel reaches the inlet face (image column 0): pieces cut off from it
       are dropped, and gaps of up to ``2 bridge`` px between open pixels of the
       inlet column are closed, beads stuck to the glass at the inlet
       (``inlet_connected``).

    Frame 0 is the reference and has no channel.

    Parameters
    ----------
    frames : FrameSource, ndarray (n, rows, cols) or sequence of 2-D arrays
        The film, frame 0 first (the undisturbed packing).
    threshold : float
        The paper's 30 % rule, see :func:`segment_channel`.
    n_frames : int, optional
        Segment only the first ``n_frames`` frames.
    window : int
        Odd number of frames of the majority vote (1: none).
    refill_frames : int
        Consecutive frames a pixel must be seen filled to close again (>= 1).
    inlet_connected : bool
        Keep only channel connected to the inlet column, and close the gaps of up to
        ``2 bridge`` px along it.
    normalise, tracers, hole_size, bead_size, edge_threshold
        As in :func:`segment_channel`.
    onset : bool
        Judge each newly open pixel by its grey value shortly before it turned
        (step 3): frame 0 is an old reference near the channel, where the packing
        has been pushed aside and its tracers have moved onto pixels that were
        white in frame 0.
    min_size : int, optional
        As in :func:`segment_channel`; default twice the single frame's.
    bridge : float, optional
        Gaps of up to ``2 bridge`` px do not cut a piece off the inlet [px]
        (default ``bead_size``).
    progress : bool
        Show a progress bar.

    Returns
    -------
    numpy.ndarray of bool, shape (n_frames, rows, cols)
    """
    thr = _check_threshold(threshold)
    bead, holes, specks = _defaults(bead_size, hole_size, min_size)
    # the hysteresis grows from pieces of at least a spot's area
    seed_size = specks
    if min_size is None:
        # a film has the inlet connection to reject what is isolated; what is left
        # are tracers moved by up to two spot areas beside the channel
        specks *= 2
    bridge = bead if bridge is None else check_positive("bridge", bridge, allow_zero=True)
    window = _check_size("window", window)
    if window < 1 or window % 2 == 0:
        raise ValueError(f"`window` must be an odd number of frames >= 1, got {window!r}")
    refill = _check_size("refill_frames", refill_frames)
    if refill < 1:
        raise ValueError(f"`refill_frames` must be >= 1, got {refill_frames!r}")
    total, get = _frame_getter(frames)
    n = total if n_frames is None else _check_size("n_frames", n_frames)
    if not 1 <= n <= total:
        raise ValueError(f"`n_frames` = {n_frames} but the film holds {total} frames")
    from tqdm.auto import tqdm

    first = np.asarray(get(0))
    reference = _Reference(first, thr, bead, tracers, allow_dark=tracers,
                           edge_threshold=_check_edge(edge_threshold), min_size=seed_size)
    seen = np.zeros((n,) + reference.shape, dtype=bool)
    for k in tqdm(range(1, n), disable=not progress, desc="segmentation", unit="frame"):
        cur = reference.check(get(k))
        seen[k] = _clean(reference.evidence(cur, normalise), holes, specks, False, bridge)

    # 1. majority over a centred window (shorter at the ends of the film); frame by
    # frame, since a running sum over the film would hold it n times in int32
    half = window // 2
    votes = seen
    if half:
        votes = np.zeros_like(seen)
        for k in range(1, n):
            lo, hi = max(k - half, 1), min(k + half + 1, n)
            s = np.count_nonzero(seen[lo:hi], axis=0)
            size = hi - lo
            # ties (at the film's end) go to the frame itself
            votes[k] = (2 * s > size) | ((2 * s == size) & seen[k])
    # 2. the channel only grows, unless it is seen filled for `refill` frames in a row:
    # a pixel closes at frame k when the vote in frames k .. k + refill - 1 is open
    # nowhere
    out = np.zeros_like(votes)
    onsets = _Onsets(reference, half + 1) if onset else None
    for k in range(1, n):
        open_ahead = np.logical_or.reduce(votes[k:min(k + refill, n)], axis=0)
        out[k] = votes[k] | (out[k - 1] & open_ahead)
        if onsets is not None:
            out[k] = onsets.judge(k, reference.check(get(k)), out[k])
        if inlet_connected:
            # connected to the inlet now, or part of the channel already accepted: a
            # stuck-bead cluster across a neck must not cut off what grew beyond it
            out[k] = _connected_to_inlet(out[k], bridge, out[k - 1])
            out[k] = _close_inlet_face(out[k], bridge)
        if holes:
            out[k] = _clean(out[k], holes, 0, False, bead)
    return out


class _Onsets:
    """The grey value of every pixel shortly before it turned channel, and the
    judgement of the pixels that did so without a white past.

    Frame 0 is the rule's reference, but near the channel the packing has been
    pushed aside: a tracer moved onto a pixel that was white in frame 0 darkens it
    as much as the channel does. The two differ in time: the air empties a patch of
    the packing within a frame interval, so its pixels fall from the white packing
    to the channel's grey level at once, while a pushed tracer creeps in and the
    pixel was already dark before it crossed the line. A pixel's onset tells where the pixel
    was white packing ``lag`` frames before it turned (at least ``_WHITE_LEVEL`` of
    the local white level, the light level divided out), or where it has fallen
    since by the rule itself, measured from that earlier grey value instead of
    frame 0's (a pixel beside the channel that the blur had darkened, a tracer
    partly over it). One that tells neither way (a moved tracer, a tracer of
    frame 0 still there) takes the side of the nearest pixel that tells, open or
    packing, as the tracers of frame 0 do in :meth:`_Reference.evidence`.

    Parameters
    ----------
    reference : _Reference
        Frame 0, its white level and the channel's grey level as measured so far.
    lag : int
        Frames between a pixel's earlier grey value and the frame it turned in;
        ``window // 2 + 1``, since the vote may switch a pixel on up to
        ``window // 2`` frames after it darkened.
    """

    def __init__(self, reference: _Reference, lag: int):
        self.reference = reference
        self.lag = lag
        # the last lag + 1 frames over their white level (the light level divided out)
        first = (reference.safe / reference.light).astype(np.float32)
        self.recent: dict[int, np.ndarray] = {0: first}
        self.start = np.full(reference.shape, -1, dtype=np.int64)
        self.before = np.ones(reference.shape, dtype=np.float32)

    def judge(self, k: int, cur: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """``mask``, the channel of frame ``k`` (grey values ``cur``), with the pixels
        whose onset tells nothing given the side of the nearest pixel that tells;
        frames must come in order."""
        ref = self.reference
        gain = ref._gain(cur / ref.safe)
        self.recent[k] = (cur / (gain * ref.light)).astype(np.float32)
        self.recent.pop(k - self.lag - 1, None)
        turned = mask & (self.start < 0)
        self.start[turned] = k
        self.start[~mask] = -1
        if turned.any():
            # frames before the film's start are frame 0
            self.before[turned] = self.recent[max(k - self.lag, 0)][turned]
        # a pixel darkened beforehand (blur beside the channel, a tracer partly
        # over it) still tells when it has fallen by the rule since then
        dark = ref.channel_level or 0.0
        fell = self.recent[k] - dark < ref.threshold * (self.before - dark)
        silent = mask & (self.before < _WHITE_LEVEL) & ~fell
        if not silent.any() or silent.all():
            return mask
        _, (ri, ci) = ndimage.distance_transform_edt(silent, return_indices=True)
        return np.where(silent, mask[ri, ci], mask)


def _close_inlet_face(mask: np.ndarray, bridge: float) -> np.ndarray:
    """``mask`` with the gaps of up to ``2 floor(bridge)`` px between channel pixels
    of the inlet column (image column 0) closed.

    The inlet column is the packing's initial interface with the air, pressed by the
    injection pressure over its whole length: where the channel has opened on both
    sides of a gap no longer than a bead spot, the gap is a bead stuck to the glass,
    not packing still held against the inlet. Hole filling cannot see it, since the
    image border at the inlet leaves such a spot open; in a strip along the inlet
    a spot may also span the strip and open to the packing behind it.
    """
    # as for the bridge across the packing (_disk): r whole pixels on either side
    r = int(math.floor(bridge))
    face = mask[:, 0]
    if r < 1 or not face.any():
        return mask
    # a closing by a segment of 2 r + 1 px closes the gaps of up to 2 r px
    closed = ndimage.binary_closing(face, structure=np.ones(2 * r + 1, dtype=bool)) | face
    if np.array_equal(closed, face):
        return mask
    out = mask.copy()
    out[:, 0] = closed
    return out


def channel_area(mask, pixel_size: float) -> float:
    """Area of the channel [m²]: number of True pixels times ``pixel_size²``.

    Parameters
    ----------
    mask : array_like of bool
    pixel_size : float
        [m/px].

    Examples
    --------
    >>> round(channel_area(np.ones((20, 50), dtype=bool), 0.7e-3), 10)   # 1000 px [m²]
    0.00049
    """
    arr = np.asarray(mask)
    if arr.dtype != np.bool_:
        raise TypeError(f"`mask` must be boolean (True = channel), got dtype {arr.dtype}")
    ps = check_positive("pixel_size", pixel_size)
    return float(np.count_nonzero(arr)) * ps * ps
