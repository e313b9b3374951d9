"""Frame sources: folders, multi-page TIFF, arrays; validation."""

import numpy as np
import pytest
import tifffile
from PIL import Image

from trackers.frames import FrameSource


def test_array_and_list_sources():
    data = np.arange(2 * 3 * 4, dtype=np.uint16).reshape(2, 3, 4)
    src = FrameSource(data)
    assert len(src) == 2 and src.shape == (3, 4)
    np.testing.assert_array_equal(src[1], data[1].astype(float))
    assert src[1].dtype == np.float64
    assert len(FrameSource([data[0], data[1]])) == 2
    with pytest.raises(ValueError, match="all frames must match"):
        FrameSource([data[0], data[1, :2]])
    with pytest.raises(TypeError, match="unsupported pixel type"):
        FrameSource(data.astype(np.int32))
    with pytest.raises(IndexError):
        src[2]


def test_float_frames_with_nan_are_rejected():
    data = np.ones((2, 5, 5))
    data[1, 2, 2] = np.inf
    src = FrameSource(data)
    src[0]
    with pytest.raises(ValueError, match="NaN or infinite"):
        src[1]


def test_bit_depth_check():
    data = np.full((1, 4, 4), 5000, dtype=np.uint16)
    with pytest.raises(ValueError, match="12-bit"):
        FrameSource(data, bit_depth=12)[0]
    assert FrameSource(data, bit_depth=16)[0][0, 0] == 5000.0


def test_folder_sorted_by_number(tmp_path):
    rng = np.random.default_rng(0)
    imgs = [rng.integers(0, 255, (6, 7), dtype=np.uint8) for _ in range(11)]
    for k, img in enumerate(imgs):  # names sort wrongly as text: frame_10 < frame_2
        tifffile.imwrite(tmp_path / f"frame_{k}.tif", img)
    src = FrameSource(tmp_path)
    assert len(src) == 11
    for k in (0, 2, 10):
        np.testing.assert_array_equal(src[k], imgs[k])


def test_png_folder(tmp_path):
    img = (np.arange(20, dtype=np.uint8) * 10).reshape(4, 5)
    for k in range(3):
        Image.fromarray(img + k).save(tmp_path / f"img{k:03d}.png")
    src = FrameSource(tmp_path)
    np.testing.assert_array_equal(src[2], img + 2)


def test_folder_gaps_and_mixed(tmp_path):
    a = tmp_path / "gap"
    a.mkdir()
    for k in (1, 2, 4):
        tifffile.imwrite(a / f"f{k}.tif", np.zeros((3, 3), np.uint8))
    with pytest.raises(ValueError, match="number 2 is followed by 4"):
        FrameSource(a)
    b = tmp_path / "mixed"
    b.mkdir()
    tifffile.imwrite(b / "f1.tif", np.zeros((3, 3), np.uint8))
    tifffile.imwrite(b / "f2.tif", np.zeros((3, 3), np.uint16))
    with pytest.raises(ValueError, match="all frames must match"):
        FrameSource(b)
    c = tmp_path / "size"
    c.mkdir()
    tifffile.imwrite(c / "f1.tif", np.zeros((3, 3), np.uint8))
    tifffile.imwrite(c / "f2.tif", np.zeros((3, 4), np.uint8))
    with pytest.raises(ValueError, match="all frames must match"):
        FrameSource(c)
    with pytest.raises(FileNotFoundError):
        FrameSource(tmp_path / "absent")


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_multipage_tiff(tmp_path):
    stack = np.random.default_rng(1).random((4, 5, 6)).astype(np.float32)
    path = tmp_path / "film.tif"
    tifffile.imwrite(path, stack)  # one 3-D page
    paged = tmp_path / "paged.tif"
    tifffile.imwrite(paged, stack, photometric="minisblack")  # one page per frame
    src2 = FrameSource(paged)
    assert len(src2) == 4
    np.testing.assert_allclose(src2[2], stack[2])
    src = FrameSource(path)
    assert len(src) == 4 and src.dtype == np.float32
    np.testing.assert_allclose(src[3], stack[3])


def test_damaged_files_are_named(tmp_path):
    for k in range(3):
        tifffile.imwrite(tmp_path / f"f{k}.tif", np.zeros((40, 40), np.uint16))
    data = (tmp_path / "f1.tif").read_bytes()
    (tmp_path / "f1.tif").write_bytes(data[: len(data) // 2])  # truncated pixel data
    src = FrameSource(tmp_path)
    with pytest.raises(Exception, match="f1.tif"):
        src[1]
    (tmp_path / "f2.tif").write_bytes(b"garbage" * 50)
    with pytest.raises(Exception, match="f2.tif"):
        FrameSource(tmp_path)
