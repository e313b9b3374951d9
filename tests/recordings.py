"""Small camera recordings written for the tests: Photron, Phantom CINE, video.

Each writer produces the format as the camera software does, from frames whose
values the test knows, so that reading them back through ``FrameSource`` is compared
with something independent of the reader.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np


def write_photron(path: Path, frames: np.ndarray, fps: float, bit_depth: int = 16) -> Path:
    """A ``.cih`` header and ``.mraw`` raw frames (8 or 16 bit), via pyMRAW's writer.

    Returns the path of the ``.cih`` header.
    """
    import pyMRAW

    info = {"Record Rate(fps)": f"{fps:g}", "Camera Type": "FASTCAM SA5 model test",
            "EffectiveBit Depth": 12 if bit_depth == 16 else 8}
    _, cih = pyMRAW.save_mraw(np.asarray(frames), str(Path(path).with_suffix(".cih")),
                              bit_depth=bit_depth, info_dict=info)
    return Path(cih)


def write_cine(path: Path, frames: np.ndarray, fps: int, real_bpp: int | None = None) -> Path:
    """An uncompressed grey-scale Phantom CINE file (8 or 16 bit per pixel).

    Layout of the Vision Research format: CINEFILEHEADER, BITMAPINFOHEADER, SETUP,
    tagged blocks (frame time stamps, exposures), the table of image offsets, then one
    annotated image per frame with rows stored bottom-up. The SETUP fields are laid
    out with the field list that ``pims.cine`` publishes for the format.
    """
    from pims.cine import BITMAP_INFO_FIELDS, HEADER_FIELDS, SETUP_FIELDS

    frames = np.asarray(frames)
    n, h, w = frames.shape
    bits = 8 if frames.dtype == np.uint8 else 16

    def pack(fields, values):
        out = b""
        for name, fmt in fields:
            st = struct.Struct("<" + fmt)
            value = values.get(name)
            if value is None:
                value = tuple(b"" if c == "s" else 0 for c in _codes(fmt))
            elif not isinstance(value, tuple):
                value = (value,)
            out += st.pack(*value)
        return out

    setup_values = {"frame_rate": int(fps), "frame_rate_16": int(fps) & 0xFFFF,
                    "software_version": 702, "cfa": 0, "im_width": w, "im_height": h,
                    "real_bpp": real_bpp or bits}
    setup_size = len(pack(SETUP_FIELDS, setup_values))
    setup_values["length"] = setup_size
    setup = pack(SETUP_FIELDS, setup_values)
    stamps = struct.pack(f"<{n}Q", *[(1_700_000_000 << 32) + int(k / fps * 2**32) for k in range(n)])
    exposures = struct.pack(f"<{n}I", *[int(0.5 / fps * 2**32)] * n)
    tagged = (struct.pack("<IHH", 8 + len(stamps), 1002, 1) + stamps
              + struct.pack("<IHH", 8 + len(exposures), 1003, 0) + exposures)
    off_header, off_setup = 44, 44 + 40
    off_offsets = off_setup + len(setup) + len(tagged)
    image_size = w * h * bits // 8
    first_image = off_offsets + 8 * n
    locations = [first_image + k * (8 + image_size) for k in range(n)]
    header = pack(HEADER_FIELDS, {
        "type": b"CI", "header_size": 44, "compression": 0, "version": 1,
        "first_movie_image": 0, "total_image_count": n, "first_image_no": 0,
        "image_count": n, "off_image_header": off_header, "off_setup": off_setup,
        "off_image_offsets": off_offsets, "trigger_time": 1_700_000_000 << 32})
    bitmap = pack(BITMAP_INFO_FIELDS, {
        "bi_size": 40, "bi_width": w, "bi_height": h, "bi_planes": 1,
        "bi_bit_count": bits, "bi_compression": 0, "bi_image_size": image_size})
    path = Path(path)
    with open(path, "wb") as f:
        f.write(header + bitmap + setup + tagged + struct.pack(f"<{n}Q", *locations))
        for frame in frames:
            # annotation: its own size (8 bytes with the image size), no text
            f.write(struct.pack("<II", 8, image_size))
            f.write(np.ascontiguousarray(frame[::-1]).astype("<u1" if bits == 8 else "<u2").tobytes())
    return path


def _codes(fmt: str) -> list[str]:
    """The value codes of a struct format: '4i' -> ['i'] * 4, '121s' -> ['s']."""
    out, digits = [], ""
    for c in fmt:
        if c.isdigit():
            digits += c
            continue
        count = int(digits) if digits else 1
        out += ["s"] if c == "s" else [c] * count
        digits = ""
    return out


def write_video(path: Path, frames: np.ndarray, fps: int) -> Path:
    """A lossless grey-scale video (FFV1 in Matroska) through PyAV's writer."""
    import av

    frames = np.asarray(frames)
    path = Path(path)
    with av.open(str(path), "w") as container:
        stream = container.add_stream("ffv1", rate=int(fps))
        stream.height, stream.width = frames.shape[1:]
        stream.pix_fmt = "gray16le" if frames.dtype == np.uint16 else "gray"
        fmt = "gray16le" if frames.dtype == np.uint16 else "gray"
        for frame in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(frame, format=fmt)):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    return path
