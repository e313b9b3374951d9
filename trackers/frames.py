"""Frame sources: frame ``k`` of a film as a float64 image, whatever the storage.

A :class:`FrameSource` reads from a folder of numbered TIFF/PNG files, a multi-page
TIFF, a high-speed camera's own recording, a video file, or an in-memory array
``(n_frames, rows, cols)`` / list of 2-D arrays. The kind of file follows from its
extension, and every recording is read lazily, frame by frame, by a maintained
reader:

=====================================  ===========================================
extension                              reader; frame interval from
=====================================  ===========================================
``.cih``, ``.cihx`` (+ ``.mraw``)      Photron, ``pyMRAW`` (memory-mapped 8/16 bit;
                                       packed 12 bit is unpacked in memory);
                                       ``Record Rate(fps)``
``.cine``                              Phantom, ``pims.Cine``; the setup's frame rate
``.avi``, ``.mp4``, ``.mkv``, ``.mov``  ``imageio`` with PyAV (grey conversion);
                                       the stream's average rate
``.tif``, ``.tiff`` (multi-page)       ``tifffile``; ImageJ ``finterval`` if written
folder of ``.tif``/``.png``            ``tifffile``/Pillow; none
=====================================  ===========================================

All frames must share one shape and one dtype (a mixed folder is almost always a
mistake), and a folder's numbers must be consecutive: a gap means a lost frame and
would silently double the frame interval of one DIC increment.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Sequence

import numpy as np

__all__ = ["FrameSource"]

_SUFFIXES = (".tif", ".tiff", ".png")
_PHOTRON = (".cih", ".cihx", ".mraw")
_CINE = (".cine",)
_VIDEO = (".avi", ".mp4", ".mkv", ".mov", ".m4v", ".webm")
_ALLOWED = (np.uint8, np.uint16, np.float32, np.float64)


def _check_dtype(dtype: np.dtype, where: str) -> None:
    if not any(np.dtype(dtype) == np.dtype(t) for t in _ALLOWED):
        raise TypeError(
            f"{where}: unsupported pixel type {np.dtype(dtype)}; expected 8-bit or "
            "16-bit unsigned integers (12-bit data stored in 16 bits) or float32/float64"
        )


def _frame_number(path: Path) -> int:
    numbers = re.findall(r"\d+", path.stem)
    if not numbers:
        raise ValueError(f"frame file {path.name!r} has no frame number in its name")
    return int(numbers[-1])


def _named(path: Path, err: Exception) -> Exception:
    """The same kind of error, with the file name appended to its message."""
    try:
        return type(err)(f"{err} (file {path})")
    except Exception:  # an exception type with an unusual constructor
        return OSError(f"{type(err).__name__}: {err} (file {path})")


def _probe(path: Path) -> tuple[tuple[int, ...], np.dtype]:
    """Shape and dtype of an image file without reading its pixels."""
    try:
        return _probe_unchecked(path)
    except Exception as err:
        raise _named(path, err) from err


def _probe_unchecked(path: Path) -> tuple[tuple[int, ...], np.dtype]:
    if path.suffix.lower() in (".tif", ".tiff"):
        import tifffile

        with tifffile.TiffFile(path) as tif:
            page = tif.pages[0]
            return tuple(page.shape), np.dtype(page.dtype)
    from PIL import Image

    with Image.open(path) as im:
        modes = {"L": np.uint8, "I;16": np.uint16, "I;16B": np.uint16, "F": np.float32}
        if im.mode not in modes:
            raise TypeError(f"{path.name}: unsupported PNG mode {im.mode!r}; expected grey-scale")
        return (im.size[1], im.size[0]), np.dtype(modes[im.mode])


def _read_file(path: Path) -> np.ndarray:
    try:
        return _read_file_unchecked(path)
    except Exception as err:
        raise _named(path, err) from err


def _read_file_unchecked(path: Path) -> np.ndarray:
    if path.suffix.lower() in (".tif", ".tiff"):
        import tifffile

        return tifffile.imread(path)
    from PIL import Image

    with Image.open(path) as im:
        return np.array(im)


class FrameSource:
    """Random access to the frames of a film, returned as float64 images.

    Parameters
    ----------
    source : str, Path, ndarray or sequence of ndarray
        A folder of numbered ``.tif``/``.tiff``/``.png`` files (sorted by the last
        number in each name), a multi-page TIFF file, a Photron recording
        (``.cih``/``.cihx`` header, or its ``.mraw``), a Phantom ``.cine`` file, a
        video file, a 3-D array ``(n_frames, rows, cols)``, or a list of 2-D arrays.
    bit_depth : int, optional
        Declared bit depth of integer data (e.g. 12 for a 12-bit camera stored in
        16 bits); frames with larger values are rejected.
    region : (slice, slice) or object with ``slices()``, optional
        Read only this window of every frame (rows, cols), e.g. the packing found in
        frame 0 (:func:`trackers.packing_region`); ``shape`` is then the window's.

    Examples
    --------
    >>> import numpy as np
    >>> frames = FrameSource(np.zeros((3, 4, 5), dtype=np.uint8))
    >>> len(frames), frames[2].dtype, frames.shape
    (3, dtype('float64'), (4, 5))
    """

    def __init__(self, source, *, bit_depth: int | None = None, region=None):
        self.bit_depth = None if bit_depth is None else int(bit_depth)
        if self.bit_depth is not None and not 1 <= self.bit_depth <= 16:
            raise ValueError(f"`bit_depth` must be between 1 and 16, got {bit_depth!r}")
        self._files: list[Path] | None = None
        self._array: np.ndarray | Sequence[np.ndarray] | None = None
        self._tiff_path: Path | None = None
        self._reader = None  # a recording's frame reader: k -> stored image
        self.path: Path | None = None
        #: time between frames [s] from the recording's metadata; None where the
        #: format has none (folders, arrays, plain TIFF)
        self.frame_interval: float | None = None
        #: what the recording's header says, for the record (e.g. camera, rate)
        self.metadata: dict = {}
        if isinstance(source, (str, os.PathLike)):
            path = Path(source)
            self.path = path
            suffix = path.suffix.lower()
            if path.is_dir():
                self._init_folder(path)
            elif not path.is_file():
                raise FileNotFoundError(f"frame source {str(path)!r} does not exist")
            elif suffix in _PHOTRON:
                self._init_photron(path)
            elif suffix in _CINE:
                self._init_cine(path)
            elif suffix in _VIDEO:
                self._init_video(path)
            else:
                self._init_tiff(path)
        elif isinstance(source, np.ndarray):
            if source.ndim != 3:
                raise ValueError(
                    f"an array frame source must be 3-D (n_frames, rows, cols), got shape {source.shape}"
                )
            _check_dtype(source.dtype, "frame array")
            self._array = source
            self._n = source.shape[0]
            self.shape = tuple(source.shape[1:])
            self.dtype = source.dtype
        elif isinstance(source, Sequence) and len(source) > 0:
            arrays = [np.asarray(a) for a in source]
            for k, a in enumerate(arrays):
                if a.ndim != 2:
                    raise ValueError(f"frame {k} must be a 2-D image, got shape {a.shape}")
                _check_dtype(a.dtype, f"frame {k}")
                if a.shape != arrays[0].shape or a.dtype != arrays[0].dtype:
                    raise ValueError(
                        f"frame {k} has shape {a.shape} and dtype {a.dtype}, but frame 0 "
                        f"has {arrays[0].shape} and {arrays[0].dtype}; all frames must match"
                    )
            self._array = arrays
            self._n = len(arrays)
            self.shape = tuple(arrays[0].shape)
            self.dtype = arrays[0].dtype
        else:
            raise TypeError(
                "`source` must be a folder, a TIFF file, a 3-D array or a non-empty list "
                f"of 2-D arrays, got {type(source).__name__}"
            )
        if self._n == 0:
            raise ValueError("the frame source holds no frames")
        #: shape of the frames as stored; ``shape`` is that of ``region`` when given
        self.stored_shape = tuple(self.shape)
        self.region: tuple[slice, slice] | None = None
        if region is not None:
            self._set_region(region)

    def _set_region(self, region) -> None:
        window = region.slices() if hasattr(region, "slices") else tuple(region)
        if len(window) != 2 or not all(isinstance(w, slice) and w.step in (None, 1)
                                       for w in window):
            raise TypeError(f"`region` must be two slices (rows, cols), got {region!r}")
        bounds = [w.indices(n) for w, n in zip(window, self.stored_shape)]
        if any(stop <= start for start, stop, _ in bounds):
            raise ValueError(f"`region` {region!r} leaves no pixel of the "
                             f"{self.stored_shape} px frames")
        self.region = tuple(slice(start, stop) for start, stop, _ in bounds)
        self.shape = tuple(stop - start for start, stop, _ in bounds)

    def _init_folder(self, folder: Path) -> None:
        files = sorted(p for p in folder.iterdir() if p.suffix.lower() in _SUFFIXES)
        if not files:
            raise FileNotFoundError(f"no .tif, .tiff or .png frames in {str(folder)!r}")
        numbered = sorted(((_frame_number(p), p) for p in files), key=lambda t: t[0])
        numbers = np.array([n for n, _ in numbered])
        if np.any(np.diff(numbers) == 0):
            dup = int(numbers[np.flatnonzero(np.diff(numbers) == 0)[0]])
            raise ValueError(f"frame number {dup} appears twice in {str(folder)!r}")
        gaps = np.flatnonzero(np.diff(numbers) != 1)
        if gaps.size:
            a, b = int(numbers[gaps[0]]), int(numbers[gaps[0] + 1])
            raise ValueError(
                f"frames are missing in {str(folder)!r}: number {a} is followed by {b}"
            )
        self._files = [p for _, p in numbered]
        self.first_number = int(numbers[0])
        shape, dtype = _probe(self._files[0])
        for p in self._files[1:]:
            s, d = _probe(p)
            if s != shape or d != dtype:
                raise ValueError(
                    f"{p.name} has shape {s} and dtype {d}, but {self._files[0].name} has "
                    f"{shape} and {dtype}; all frames must match"
                )
        if len(shape) != 2:
            raise ValueError(f"frames must be grey-scale 2-D images, got shape {shape}")
        _check_dtype(dtype, self._files[0].name)
        self._n = len(self._files)
        self.shape = shape
        self.dtype = dtype

    def _init_tiff(self, path: Path) -> None:
        import tifffile

        if path.suffix.lower() not in (".tif", ".tiff"):
            raise ValueError(
                f"{path.name!r} is not a film this reader knows: expected a folder, a "
                "multi-page TIFF, a Photron .cih/.cihx + .mraw, a Phantom .cine or a "
                f"video ({', '.join(_VIDEO)})")
        with tifffile.TiffFile(path) as tif:
            pages = tif.pages
            shape = tuple(pages[0].shape)
            dtype = np.dtype(pages[0].dtype)
            for k, page in enumerate(pages):
                if tuple(page.shape) != shape or np.dtype(page.dtype) != dtype:
                    raise ValueError(
                        f"page {k} of {path.name} has shape {page.shape} and dtype "
                        f"{page.dtype}, page 0 has {shape} and {dtype}"
                    )
            n = len(pages)
            imagej = tif.imagej_metadata or {}
        interval = imagej.get("finterval")
        if isinstance(interval, (int, float)) and interval > 0:
            self.frame_interval = float(interval)
        if n == 1 and len(shape) == 3:
            # a whole stack stored as one 3-D page (some writers do this for floats):
            # it has to be read in one piece, so keep it in memory
            stack = tifffile.imread(path)
            _check_dtype(stack.dtype, path.name)
            self._array = stack
            self._n = stack.shape[0]
            self.shape = tuple(stack.shape[1:])
            self.dtype = stack.dtype
            return
        if len(shape) != 2:
            raise ValueError(f"TIFF pages must be grey-scale 2-D images, got shape {shape}")
        _check_dtype(dtype, path.name)
        self._tiff_path = path
        self._n = n
        self.shape = shape
        self.dtype = dtype

    def _init_photron(self, path: Path) -> None:
        import pyMRAW

        header = path
        if path.suffix.lower() == ".mraw":
            candidates = [path.with_suffix(e) for e in (".cihx", ".cih")]
            found = [c for c in candidates if c.is_file()]
            if not found:
                raise FileNotFoundError(
                    f"the Photron recording {path.name} has no header: expected "
                    f"{candidates[0].name} or {candidates[1].name} beside it")
            header = found[0]
        raw_file = header.with_suffix(".mraw")
        if not raw_file.is_file():
            raise FileNotFoundError(f"the Photron header {header.name} has no image file "
                                    f"{raw_file.name} beside it")
        try:
            images, cih = pyMRAW.load_video(str(header))
        except Exception as err:
            raise ValueError(f"cannot read the Photron recording {header}: {err}") from err
        if images.ndim != 3:
            raise ValueError(f"{header.name}: expected grey-scale frames, got shape {images.shape}")
        size = images.shape[0] * images.shape[1] * images.shape[2] * images.dtype.itemsize
        if int(cih.get("Color Bit", 0)) in (8, 16) and raw_file.stat().st_size < size:
            raise ValueError(f"{raw_file.name} holds {raw_file.stat().st_size} bytes, fewer than "
                             f"the {size} its header announces: the recording is truncated")
        _check_dtype(images.dtype, header.name)
        self.metadata = dict(cih)
        rate = cih.get("Record Rate(fps)")
        if isinstance(rate, (int, float)) and rate > 0:
            self.frame_interval = 1.0 / float(rate)
        effective = cih.get("EffectiveBit Depth")
        if self.bit_depth is None and isinstance(effective, int) and images.dtype == np.uint16:
            # a 12-bit sensor stored in 16 bits: values above 4095 are an error
            self.bit_depth = effective if effective in range(9, 17) else None
        self._array = images
        self._n = images.shape[0]
        self.shape = tuple(images.shape[1:])
        self.dtype = images.dtype

    def _init_cine(self, path: Path) -> None:
        import pims

        try:
            cine = pims.Cine(str(path))
        except Exception as err:
            raise ValueError(f"cannot read the CINE file {path}: {err}") from err
        if cine.cfa != 0:
            raise ValueError(f"{path.name} is a colour recording (CFA {cine.cfa}); only "
                             "grey-scale films are supported")
        width, height = cine.frame_shape
        self._cine = cine  # keeps the file open for lazy reads
        self._reader = lambda k: cine.get_frame(k)
        self._n = len(cine)
        self.shape = (int(height), int(width))
        self.dtype = np.dtype(cine.pixel_type)
        _check_dtype(self.dtype, path.name)
        rate = cine.frame_rate
        if rate:
            self.frame_interval = 1.0 / float(rate)
        real_bpp = cine.setup_fields_dict.get("real_bpp")
        if self.bit_depth is None and self.dtype == np.uint16 and real_bpp in range(9, 17):
            self.bit_depth = int(real_bpp)
        self.metadata = {"frame_rate": rate, "real_bpp": real_bpp,
                         "image_count": cine.image_count}

    def _init_video(self, path: Path) -> None:
        import av
        import imageio.v3 as iio

        try:
            with av.open(str(path)) as container:
                stream = container.streams.video[0]
                rate = stream.average_rate or stream.base_rate
                pix_fmt = stream.codec_context.pix_fmt or ""
                # count the frames from the packets, without decoding them
                n = sum(1 for packet in container.demux(stream) if packet.size)
                width, height = stream.codec_context.width, stream.codec_context.height
        except Exception as err:
            raise ValueError(f"cannot read the video {path}: {err}") from err
        fmt = "gray16le" if pix_fmt.startswith(("gray16", "gray12", "gray10")) else "gray"
        reader = iio.imopen(str(path), "r", plugin="pyav")
        self._video = reader
        self._reader = lambda k: reader.read(index=k, format=fmt)
        self._n = n
        self.shape = (int(height), int(width))
        self.dtype = np.dtype(np.uint16 if fmt == "gray16le" else np.uint8)
        if rate:
            self.frame_interval = 1.0 / float(rate)
        self.metadata = {"codec": stream.codec_context.name, "pix_fmt": pix_fmt,
                         "frame_rate": float(rate) if rate else None}

    def __len__(self) -> int:
        return self._n

    def raw(self, k: int) -> np.ndarray:
        """Frame ``k`` in its stored dtype (its ``region`` window when one is set)."""
        k = int(k)
        if not 0 <= k < self._n:
            raise IndexError(f"frame index {k} out of range for {self._n} frames")
        if self._reader is not None:
            try:
                data = np.asarray(self._reader(k))
            except Exception as err:
                raise _named(self.path, err) from err
        elif self._files is not None:
            data = _read_file(self._files[k])
        elif self._tiff_path is not None:
            import tifffile

            data = tifffile.imread(self._tiff_path, key=k)
        else:
            data = np.asarray(self._array[k])  # type: ignore[index]
        if data.shape != self.stored_shape or data.dtype != self.dtype:
            raise ValueError(
                f"frame {k} has shape {data.shape} and dtype {data.dtype}, expected "
                f"{self.stored_shape} and {self.dtype}"
            )
        return data if self.region is None else data[self.region]

    def __getitem__(self, k: int) -> np.ndarray:
        """Frame ``k`` as float64 grey values (no rescaling), validated."""
        data = self.raw(k)
        if np.issubdtype(data.dtype, np.integer):
            if self.bit_depth is not None and data.max(initial=0) >= 2**self.bit_depth:
                raise ValueError(
                    f"frame {k} has values up to {int(data.max())}, more than a "
                    f"{self.bit_depth}-bit camera records"
                )
            return data.astype(np.float64)
        out = data.astype(np.float64)
        if not np.all(np.isfinite(out)):
            raise ValueError(
                f"frame {k} contains {int(np.count_nonzero(~np.isfinite(out)))} NaN or "
                "infinite pixels"
            )
        return out

    def __iter__(self):
        for k in range(self._n):
            yield self[k]
