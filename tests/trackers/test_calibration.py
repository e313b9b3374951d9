"""The packing, the inlet line and the pixel size found in frame 0 of a film.

The frames are rendered by the virtual experiment (the packing alone, as the
renderer knows it) and then placed in a larger picture of the cell's frame at a known
offset, so the truth is the offset, not anything the detection computes.
"""

import numpy as np
import pytest

from trackers import FrameSource
from trackers.calibration import (
    CalibrationError,
    calibrate_film,
    packing_region,
    pixel_size_from_image,
)


@pytest.fixture(scope="module")
def film():
    """A small realistic virtual film, 100 x 200 px at 1 mm/px (0.2 x 0.1 m)."""
    import tempfile
    from pathlib import Path

    from pde_granular.virtual.camera import Camera
    from pde_granular.virtual.experiment import run_virtual_experiment

    with tempfile.TemporaryDirectory() as tmp:
        ex = run_virtual_experiment(Path(tmp) / "v", p_in=200e3, n_frames=6, length=0.2,
                                    width=0.1, spacing=5e-3, pixel_size=1e-3, camera=Camera(),
                                    seed=3, keep_frames=True, write_frames=False,
                                    progress=False)
    return ex.frames


def in_cell_frame(frames, top, bottom, left, right, seed=0):
    """``frames`` placed in a picture of the cell's frame: dull grey metal with its
    own noise and texture around the packing, and a dark inlet chamber on the left."""
    rng = np.random.default_rng(seed)
    n, rows, cols = frames.shape
    shape = (rows + top + bottom, cols + left + right)
    metal = 60 + 15 * rng.standard_normal(shape)
    metal[:, : max(left - 3, 0)] = 12 + 3 * rng.standard_normal((shape[0], max(left - 3, 0)))
    out = np.empty((n,) + shape, frames.dtype)
    for k in range(n):
        out[k] = np.clip(metal + 3 * rng.standard_normal(shape), 0, 255).astype(frames.dtype)
        out[k, top:top + rows, left:left + cols] = frames[k]
    return out


def test_the_virtual_packing_is_the_whole_frame(film):
    region = packing_region(film[0])
    assert region.is_whole(film.shape[1:])
    assert region.edges == (0.0, 100.0, 0.0, 200.0)
    assert pixel_size_from_image(film[0], 0.2) == pytest.approx(1e-3, rel=1e-12)


@pytest.mark.parametrize("top, bottom, left, right", [(7, 5, 11, 9), (0, 13, 4, 0), (21, 2, 30, 17)])
def test_packing_and_inlet_line_at_a_known_offset(film, top, bottom, left, right):
    padded = in_cell_frame(film, top, bottom, left, right)
    region = packing_region(padded[0])
    assert region.slices() == (slice(top, top + 100), slice(left, left + 200))
    assert region.inlet_col == left
    # the sharp edges of the picture lie on pixel edges; the tracers and the blur of
    # the packing's own border pixels move the crossing by a fraction of a pixel
    np.testing.assert_allclose(region.edges, (top, top + 100, left, left + 200), atol=0.25)
    calib = calibrate_film(padded[0], 0.2, 0.1)
    assert calib.pixel_size == pytest.approx(1e-3, rel=2e-3)
    # the film read through the packing's window is the packing, frame by frame
    source = FrameSource(padded, region=region)
    assert source.shape == (100, 200) and source.stored_shape == padded.shape[1:]
    for k in (0, 5, 2):
        np.testing.assert_array_equal(source.raw(k), film[k])
        np.testing.assert_array_equal(source[k], film[k].astype(float))


def test_blurred_edges_are_found_to_a_fraction_of_a_pixel(film):
    # a picture four times finer, the packing starting 2 fine pixels into a coarse
    # one; the camera averages 4 x 4 fine pixels and blurs: the edges fall at x.5
    from scipy import ndimage

    fine = np.kron(film[0].astype(float), np.ones((4, 4)))
    picture = np.full((fine.shape[0] + 4 * 12, fine.shape[1] + 4 * 20), 40.0)
    picture[4 * 5 + 2: 4 * 5 + 2 + fine.shape[0], 4 * 9 + 2: 4 * 9 + 2 + fine.shape[1]] = fine
    coarse = picture.reshape(picture.shape[0] // 4, 4, picture.shape[1] // 4, 4).mean(axis=(1, 3))
    coarse = ndimage.gaussian_filter(coarse, 0.8)
    region = packing_region(coarse)
    np.testing.assert_allclose(region.edges, (5.5, 105.5, 9.5, 209.5), atol=0.1)
    assert region.length_px == pytest.approx(200, abs=0.1)
    assert pixel_size_from_image(coarse, 0.2) == pytest.approx(1e-3, rel=5e-4)


def test_a_bright_reflection_on_the_frame_is_not_packing(film):
    padded = in_cell_frame(film, 6, 6, 20, 12)[0].astype(float)
    padded[:, 4:6] = 250.0  # a glare line on the inlet side of the frame
    region = packing_region(padded)
    assert region.slices() == (slice(6, 106), slice(20, 220))


def test_a_wrong_pixel_size_or_cell_is_named_with_its_numbers(film):
    padded = in_cell_frame(film, 7, 5, 11, 9)[0]
    assert calibrate_film(padded, 0.2, 0.1, pixel_size=1.02e-3).pixel_size == 1.02e-3
    with pytest.raises(CalibrationError, match=r"pixel_size = 0.0011 m/px disagrees with the "
                                               r"film: its packing spans 200(\.\d)? px along x "
                                               r"\(columns 11-210 of frame 0\).*\+10.\d %"):
        calibrate_film(padded, 0.2, 0.1, pixel_size=1.1e-3)
    # a cell drawn 0.12 m wide: rows and columns disagree on the pixel size
    with pytest.raises(CalibrationError, match=r"spans (99\.\d+|100(\.\d+)?) x 200(\.\d+)? px.*width 0.12 m "
                                               r"gives 0.0012\d* m/px.*\+20.\d %"):
        calibrate_film(padded, 0.2, 0.12)


def test_a_dark_frame_0_is_refused():
    with pytest.raises(ValueError, match="frame 0 is dark"):
        packing_region(np.zeros((10, 20)))
    with pytest.raises(TypeError, match="two slices"):
        FrameSource(np.zeros((2, 10, 20), np.uint8), region=(slice(0, 5),))
    with pytest.raises(ValueError, match="leaves no pixel"):
        FrameSource(np.zeros((2, 10, 20), np.uint8), region=(slice(5, 5), slice(0, 20)))
