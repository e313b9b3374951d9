"""Frames and ground truth of the whole virtual experiment."""

import numpy as np
from conftest import storage_tolerance
import pytest
import tifffile
import xarray as xr
from scipy import ndimage

from pde_granular.geometry import HeleShawCell
from pde_granular.io.schema import truth_file_schema
from pde_granular.virtual.experiment import run_virtual_experiment
from pde_granular.virtual.render import (
    ImageGeometry,
    channel_mask_image,
    render_frame,
    tracer_pattern,
)
from pde_granular.virtual.speckle import render_speckles

CELL = HeleShawCell(length=0.2, width=0.1, spacing=5e-3)  # 40 x 20 cells
GEOM = ImageGeometry(CELL, (64, 128))


def segment(frame, first, threshold=0.3):
    """The paper's rule, written out: channel where below 30 % of the first frame."""
    return np.asarray(frame, float) < threshold * np.asarray(first, float)


def iou(a, b):
    return np.count_nonzero(a & b) / np.count_nonzero(a | b)


def test_frame_shape_dtype_and_pixel_mask():
    rng = np.random.default_rng(0)
    pattern = tracer_pattern(GEOM, rng)
    frame = render_frame(pattern, GEOM, noise=0.01, rng=rng)
    assert frame.shape == (64, 128) and frame.dtype == np.uint8
    assert render_frame(pattern, GEOM, bit_depth=16).dtype == np.uint16
    assert render_frame(pattern, GEOM, bit_depth=None).dtype == np.float64
    # about 10 % of the area is darkened noticeably by tracers
    f = render_frame(pattern, GEOM, bit_depth=None)
    dark = np.mean(f < 0.85 * 0.75)
    assert 0.04 < dark < 0.25
    mask = np.zeros(CELL.shape, dtype=bool)
    mask[:10, 5:8] = True  # x < 50 mm, 25 mm <= y < 40 mm
    img = channel_mask_image(mask, GEOM)
    x, y = np.meshgrid(GEOM.x, GEOM.y)
    np.testing.assert_array_equal(img, (x < 0.05) & (y >= 0.025) & (y < 0.04))
    # the grid mask is recovered from the pixels by the geometry's area rule
    np.testing.assert_array_equal(CELL.mask_from_image(img), mask)


@pytest.mark.parametrize("blur, noise", [(0.0, 0.0), (0.5, 0.02)])
def test_thirty_percent_rule_recovers_the_channel(blur, noise):
    rng = np.random.default_rng(1)
    pattern = tracer_pattern(GEOM, rng)
    mask = np.zeros(CELL.shape, dtype=bool)
    mask[:14, 9:11] = True
    mask[6:9, 4:9] = True
    mask[0, 15:17] = True
    kw = dict(blur=blur, noise=noise, rng=rng)
    first = render_frame(pattern, GEOM, **kw)
    shift = rng.normal(0, 0.8, (len(pattern), 2))  # beads moved a little
    truth = channel_mask_image(mask, GEOM)
    frame = render_frame(pattern, GEOM, shift, truth, **kw)
    found = segment(frame, first)
    assert iou(found, truth) >= 0.98
    if blur == 0 and noise == 0:
        np.testing.assert_array_equal(found, truth)


def test_uniform_subpixel_shift_puts_speckles_where_they_belong():
    rng = np.random.default_rng(2)
    pattern = tracer_pattern(GEOM, rng)
    shift = (0.37, -0.61)  # px
    moved = render_frame(pattern, GEOM, np.tile(shift, (len(pattern), 1)), bit_depth=None)
    direct = 0.85 * (1 - np.minimum(
        render_speckles(pattern, GEOM.shape, shift, background=0.0), 0.6))
    np.testing.assert_allclose(moved, direct, rtol=0, atol=1e-14)
    still = render_frame(pattern, GEOM, bit_depth=None)
    assert np.abs(moved - still).max() > 0.1  # the shift is visible


def test_renderer_rejects_bad_levels():
    pattern = tracer_pattern(GEOM, np.random.default_rng(0))
    with pytest.raises(ValueError, match="max_darkening"):
        render_frame(pattern, GEOM, max_darkening=0.8)
    with pytest.raises(ValueError, match="channel_level"):
        render_frame(pattern, GEOM, channel_level=0.2)
    with pytest.raises(ValueError, match="image_shape"):
        ImageGeometry(CELL, (64,))


@pytest.fixture(scope="module")
def experiment(tmp_path_factory):
    out = tmp_path_factory.mktemp("virtual")
    return run_virtual_experiment(
        out, p_in=150e3, n_frames=25, length=0.2, width=0.1, spacing=5e-3,
        image_shape=(64, 128), pixel_size=None, threshold_min=2e5, threshold_max=8e5,
        mobility=5e-7, fluidisation_time=0.0, noise=0.01, seed=3, progress=False,
        keep_frames=True,
    )


def test_experiment_writes_frames_and_truth_with_units(experiment):
    ex = experiment
    assert len(ex.frame_paths) == 25
    assert [p.name for p in ex.frame_paths[:2]] == ["frame_0000.tif", "frame_0001.tif"]
    first = tifffile.imread(ex.frame_paths[0])
    assert first.shape == (64, 128) and first.dtype == np.uint8
    np.testing.assert_array_equal(tifffile.imread(ex.frame_paths[-1]), ex.frames[-1])
    with ex.open_truth() as ds:
        for name, var in ds.variables.items():
            assert "units" in var.attrs, name
            assert "long_name" in var.attrs, name
        assert ds.sizes["time"] == 25
        assert ds["pressure"].dims == ("time", "x", "y")
        assert ds["channel_mask_image"].dims == ("time", "row", "col")
        # float32 rounded within PRESSURE_ROUNDING p_in (io.schema; 1 Pa steps at
        # 150 kPa): equal to that and to float32's precision
        digits = truth_file_schema(150e3)["pressure"].least_significant_digit
        np.testing.assert_allclose(ds["pressure"].values, ex.pressure, rtol=1.2e-7,
                                   atol=1.0001 * 0.5 * 10.0**-digits)
        assert np.abs(ds["pressure"].values - ex.pressure).max() > 0  # it is rounded
        np.testing.assert_array_equal(ds["channel_mask"].values.astype(bool), ex.channel_masks)
        assert ds.attrs["p_in"] == 150e3


def test_experiment_truth_is_consistent(experiment):
    ex = experiment
    masks = ex.channel_masks
    assert ex.cell.shape == (80, 40) and ex.refinement == 2  # twice the 5 mm grid
    assert not masks[0].any() and masks[-1].sum() > 20
    assert all(not (a & ~b).any() for a, b in zip(masks, masks[1:]))
    # the segmented frames give the true channel
    for k in (5, 15, 24):
        assert iou(segment(ex.frames[k], ex.frames[0]), ex.channel_masks_image[k]) >= 0.98
    # bead mass conserved to round-off, nothing above random close packing, the
    # packing compacted as the channel opened
    area = ex.cell.cell_area
    mass = ex.solid_fraction.reshape(25, -1).sum(axis=1) * area
    np.testing.assert_allclose(mass, mass[0], rtol=1e-12)
    assert ex.solid_fraction.max() <= 0.64 + 1e-12
    free = ~masks[-1]
    assert ex.solid_fraction[-1][free].mean() > ex.solid_fraction[0].mean()
    assert np.all(np.isnan(ex.velocity[-1][:, masks[-1]]))
    assert np.any(np.hypot(*ex.velocity[-1])[free] > 0)
    # the channel of frame k is at the injection pressure in frame k
    assert np.all(ex.pressure[masks] == 150e3)
    with ex.open_truth() as ds:
        # bead area the projection could not place: round-off of the total at most
        assert ds.attrs["overflow"] <= 1e-12 * ds.attrs["bead_area_initial"]
        assert ds["velocity_divergence"].attrs["units"] == "s-1"


def test_project_segmentation_recovers_the_channel_image(experiment):
    """The analysis side (segmentation, mask transfer to the grid) reads the frames."""
    segmentation = pytest.importorskip("trackers.segmentation")
    from trackers.channel_mask import masks_on_grid

    ex = experiment
    plain = dict(normalise=False, tracers=False, hole_size=0, min_size=0, edge_threshold=None)
    for k in (10, 24):
        # the ideal camera: the paper's bare rule is exact
        found = segmentation.segment_channel(ex.frames[k], ex.frames[0], **plain)
        np.testing.assert_array_equal(found, ex.channel_masks_image[k])
        # the defaults fill holes and drop specks of a bead's size (about 20 px)
        robust = segmentation.segment_channel(ex.frames[k], ex.frames[0])
        assert iou(robust, ex.channel_masks_image[k]) >= 0.95
    # on the analysis grid (5 mm) the voted masks match the truth averaged onto it,
    # where that average is not a tie (a coarse cell half channel, as along a strip
    # one fine row deep, has no majority to recover)
    coarse = HeleShawCell(length=0.2, width=0.1, spacing=5e-3,
                          pixel_size=ex.geometry.pixel_size_x)
    grid = masks_on_grid(ex.frames, coarse, source="frames")
    fraction = ex.on_grid(ex.channel_masks.astype(float), coarse)[-1]
    decided = fraction != 0.5
    assert decided.sum() > 0.9 * decided.size
    assert iou(grid[-1][decided], fraction[decided] > 0.5) > 0.9


def test_frames_draw_the_tracers_at_their_true_positions(experiment):
    ex = experiment
    k = 20
    assert np.abs(ex.tracer_displacement[k]).max() > 0.3  # px: the beads did move
    clean = render_frame(ex.pattern, ex.geometry, ex.tracer_displacement[k],
                         ex.channel_masks_image[k], bit_depth=None)
    # the stored frame differs from the clean render only by noise (σ = 0.01) and
    # 8-bit rounding
    diff = ex.frames[k] / 255.0 - clean
    assert np.abs(diff).max() < 6 * 0.01 + 1 / 255
    assert abs(diff.std() - 0.01) < 0.002
    moved = render_frame(ex.pattern, ex.geometry, None, ex.channel_masks_image[k],
                         bit_depth=None)
    assert np.abs(ex.frames[k] / 255.0 - moved).max() > 0.2
    with xr.open_dataset(ex.truth_path) as ds:
        np.testing.assert_allclose(ds["tracer_displacement_x"][k], ex.tracer_displacement[k, :, 0],
                                   rtol=0, atol=storage_tolerance("tracer_displacement_x"))
        assert ds["tracer_displacement_y"].attrs["units"] == "px"


def test_fine_truth_averages_onto_the_analysis_grid(experiment):
    ex = experiment
    coarse = HeleShawCell(length=0.2, width=0.1, spacing=5e-3)
    p = ex.on_grid(ex.pressure, coarse)
    assert p.shape == (25,) + coarse.shape
    # the history is float32: means taken in float32 and float64 differ by ~1e-7
    np.testing.assert_allclose(p[:, 3, 7], ex.pressure[:, 6:8, 14:16].mean(axis=(1, 2)), rtol=1e-6)
    # the app's restriction agrees
    from pde_granular.app.compare import restrict_to

    np.testing.assert_allclose(restrict_to(ex.pressure, coarse.shape), p, rtol=1e-6)


def test_experiment_is_reproducible(tmp_path, experiment):
    again = run_virtual_experiment(
        tmp_path, p_in=150e3, n_frames=8, length=0.2, width=0.1, spacing=5e-3,
        image_shape=(64, 128), pixel_size=None, threshold_min=2e5, threshold_max=8e5,
        mobility=5e-7, fluidisation_time=0.0, noise=0.01, seed=3, progress=False,
        write_frames=False,
    )
    np.testing.assert_array_equal(again.channel_masks, experiment.channel_masks[:8])
    # rerunning into the folder of a longer run leaves only the new frames
    kw = dict(p_in=150e3, length=0.2, width=0.1, spacing=5e-3, image_shape=(64, 128),
              pixel_size=None, progress=False)
    run_virtual_experiment(tmp_path / "rerun", n_frames=5, **kw)
    shorter = run_virtual_experiment(tmp_path / "rerun", n_frames=3, **kw)
    assert sorted(p.name for p in shorter.frames_dir.glob("*.tif")) == [
        p.name for p in shorter.frame_paths]
    np.testing.assert_allclose(again.displacement, experiment.displacement[:8])
    assert again.frame_paths == []
    with pytest.raises(ValueError, match="image_shape"):
        run_virtual_experiment(tmp_path, length=0.2, width=0.1, image_shape=(10, 10),
                               pixel_size=2.5e-3, progress=False)
    with pytest.raises(ValueError, match="n_frames"):
        run_virtual_experiment(tmp_path, n_frames=1, progress=False)


@pytest.mark.slow
def test_dic_of_virtual_frames_recovers_the_true_increments(tmp_path):
    """End to end: the project's DIC on two rendered frames against the truth file."""
    from trackers.dic.engine import correlate

    ex = run_virtual_experiment(
        tmp_path, p_in=200e3, n_frames=21, length=0.35, width=0.16, spacing=5e-3,
        pixel_size=1e-3, noise=0.005, seed=1, progress=False, keep_frames=True,
        write_frames=False,
    )
    k = 20
    res = correlate(ex.frames[k - 1].astype(float), ex.frames[k].astype(float),
                    subset_radius=15, step=5, roi=~ex.channel_masks_image[k - 1])
    rows, cols = res.y.values.astype(int), res.x.values.astype(int)
    with xr.open_dataset(ex.truth_path) as ds:
        tu = ds["displacement_x_image"][k].values[np.ix_(rows, cols)]
        tv = ds["displacement_y_image"][k].values[np.ix_(rows, cols)]
    ok = np.isfinite(res.u.values) & np.isfinite(tu)
    assert ok.sum() > 500
    moving = ok & (np.hypot(tu, tv) > 0.1)
    assert moving.sum() > 50
    err = np.hypot(res.u.values - tu, res.v.values - tv)
    # subsets of 31 px average a velocity that varies on the 5 mm grid scale, so
    # moving points match to tens of per cent and still points to a few 0.01 px
    assert np.sqrt(np.mean(err[ok] ** 2)) < 0.1
    assert np.median(err[moving] / np.hypot(tu, tv)[moving]) < 0.3


def test_rheology_fit_on_the_truth_recovers_mobility_and_threshold(tmp_path):
    """With a uniform threshold the Bingham fit of eq:alphafit is exact on the truth.

    Without the compaction spreading: its granular-stress flux is a second bead
    velocity beside the Bingham law's (the next test)."""
    coupling = pytest.importorskip("trackers.coupling")
    from pde_granular.analysis.profiles import gradient_magnitude

    ex = run_virtual_experiment(
        tmp_path, p_in=150e3, n_frames=15, length=0.2, width=0.1, spacing=5e-3,
        image_shape=(64, 128), pixel_size=None, threshold_min=5e5, threshold_max=5e5,
        flow_threshold_length=0.0, flow_threshold_factor=1.0, fluidisation_time=0.0,
        mobility=5e-7, noise=0.0, seed=4, progress=False, open_fraction=0.2,
        write_frames=False, compaction_diffusivity=0.0,
    )
    k = 14
    mask = ex.channel_masks[k]
    h = ex.cell.spacings[0]
    grad = gradient_magnitude(np.where(mask, 150e3, ex.pressure[k]), h, 150e3)
    speed = np.hypot(*ex.velocity[k])
    # away from the channel (no deposit) and from jammed cells (projection)
    far = ~ndimage.binary_dilation(mask, iterations=3)
    # the projection's fluxes reach one cell beyond the jammed set
    loose = ~ndimage.binary_dilation(ex.solid_fraction[k] >= 0.63, iterations=2)
    moving = (speed > 0) & far & loose
    assert moving.sum() > 20 and ex.mobility[k] > 0
    fit = coupling.bingham_fit(grad[moving], speed[moving], gap=1e-3)
    # the stored velocity is the face flux over the solid fraction, whose donor-cell
    # and face averages blur the cell-centred Bingham law by a few per cent
    assert fit.alpha == pytest.approx(ex.mobility[k], rel=0.15)
    assert fit.threshold_gradient == pytest.approx(5e5, rel=0.15)

