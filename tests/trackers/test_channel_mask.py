"""ChannelMaskTracker and PressureStorageTracker in real py-pde runs."""

import numpy as np
import pytest
import xarray as xr
from conftest import growing_finger_masks
from pde import MemoryStorage

from pde_granular import HeleShawCell, PorePressurePDE, diffusivity, porosity_from_channel_area
from pde_granular.references.crank_nicolson import crank_nicolson_reference
from trackers import ChannelMaskTracker, PressureStorageTracker, masks_on_grid

P_IN = 1e5
D = 0.32
FRAME = 1e-3


@pytest.fixture
def cell():
    return HeleShawCell(length=0.06, width=0.032, spacing=2e-3)


def test_agrees_with_crank_nicolson_reference_frame_by_frame(cell):
    """py-pde's Crank–Nicolson at the reference's own step, masks injected by the
    tracker, against the independent sparse-LU implementation of eq:C-N."""
    n_frames, alpha = 20, 0.2
    masks = growing_finger_masks(cell.shape, n_frames, seed=1)
    assert all((masks[k] != masks[k + 1]).any() for k in range(n_frames - 1))
    reference = crank_nicolson_reference(cell, P_IN, D, masks, FRAME, alpha=alpha)
    dt = FRAME / round(FRAME / (alpha * cell.spacings[0] ** 2 / D))

    eq = PorePressurePDE(cell, P_IN, diffusivity=D)
    storage = MemoryStorage()
    eq.solve(eq.initial_state(), t_range=n_frames * FRAME, dt=dt, solver="crank-nicolson",
             backend="numba", tracker=[ChannelMaskTracker(masks, FRAME, pde=eq), storage.tracker(FRAME)])
    assert len(storage) == n_frames + 1
    for k in range(n_frames):
        # the record at t_{k+1} already holds the mask of frame k+1
        expected = reference[k].copy()
        if k + 1 < n_frames:
            expected[masks[k + 1]] = P_IN
        np.testing.assert_allclose(storage.data[k + 1], expected, rtol=0, atol=1e-4 * P_IN)
    assert eq.compilations == 1
    assert eq.mask_updates == n_frames


def test_porosity_follows_channel_area(cell):
    masks = growing_finger_masks(cell.shape, 5, seed=2)
    eq = PorePressurePDE(cell, P_IN, porosity=0.56)
    tracker = ChannelMaskTracker(masks, FRAME, pde=eq, update_porosity=True)
    eq.solve(eq.initial_state(), t_range=5 * FRAME, dt=FRAME / 400, solver="euler",
             backend="numba", tracker=[tracker])
    areas = masks.sum(axis=(1, 2)) * cell.cell_area
    expected = porosity_from_channel_area(areas, cell.area)
    np.testing.assert_allclose(tracker.porosities, expected)
    assert eq.diffusivity_value == pytest.approx(diffusivity(expected[-1]))


def test_storage_file_layout_and_units(cell, tmp_path):
    masks = growing_finger_masks(cell.shape, 4, seed=3)
    eq = PorePressurePDE(cell, P_IN, diffusivity=D)
    path = tmp_path / "pressure.nc"
    memory = MemoryStorage()
    eq.solve(eq.initial_state(), t_range=4 * FRAME, dt=FRAME / 400, solver="euler", backend="numba",
             tracker=[ChannelMaskTracker(masks, FRAME, pde=eq),
                      PressureStorageTracker(path, eq, FRAME), memory.tracker(FRAME)])
    with xr.open_dataset(path) as ds:
        assert ds["pressure"].dims == ("time", "x", "y")
        np.testing.assert_allclose(ds["time"], np.arange(5) * FRAME)
        np.testing.assert_allclose(ds["x"], cell.x)
        for name in list(ds.data_vars) + ["x", "y", "time"]:
            assert "units" in ds[name].attrs, name
            assert "long_name" in ds[name].attrs, name
        assert ds.attrs["p_in"] == P_IN
        assert ds.attrs["terms"] == "diffusion"
        np.testing.assert_array_equal(ds["pressure"].values, np.array(memory.data))
        mask = ds["channel_mask"].values.astype(bool)
        np.testing.assert_array_equal(mask[:4], masks)
        assert np.all(ds["pressure"].values[mask] == P_IN)


def test_grey_frames_are_segmented_with_the_30_percent_rule():
    # 1 mm pixels over the 6 cm x 3.2 cm packing: the cell says so (the image shape
    # no longer sets the scale)
    cell = HeleShawCell(length=0.06, width=0.032, spacing=2e-3, pixel_size=1e-3)
    rows, cols = 32, 60
    rng = np.random.default_rng(4)
    first = rng.uniform(100, 200, (rows, cols))
    second = first.copy()
    second[10:20, :30] *= 0.2  # dark channel
    masks = masks_on_grid([first, second], cell, source="frames")
    assert not masks[0].any()
    expected = np.zeros(cell.shape, dtype=bool)
    expected[:15, 5:10] = True
    np.testing.assert_array_equal(masks[1], expected)


def test_non_boolean_masks_are_rejected(cell):
    with pytest.raises(TypeError, match="boolean"):
        masks_on_grid([np.zeros(cell.shape)], cell)


def test_wrong_mask_shape_for_pde(cell):
    eq = PorePressurePDE(cell, P_IN, diffusivity=D)
    with pytest.raises(ValueError, match="shape"):
        eq.set_channel_mask(np.zeros((3, 3), dtype=bool))


def test_frame_interval_must_fit_the_time_step(cell):
    masks = growing_finger_masks(cell.shape, 3)
    eq = PorePressurePDE(cell, P_IN, diffusivity=D)
    with pytest.raises(ValueError, match="whole multiple"):
        eq.solve(eq.initial_state(), t_range=2 * FRAME, dt=FRAME / 3.7, solver="euler",
                 backend="numba", tracker=[ChannelMaskTracker(masks, FRAME, pde=eq)])


def test_time_span_beyond_the_masks(cell):
    masks = growing_finger_masks(cell.shape, 3)
    eq = PorePressurePDE(cell, P_IN, diffusivity=D)
    with pytest.raises(ValueError, match="cover only"):
        eq.solve(eq.initial_state(), t_range=10 * FRAME, dt=FRAME / 400, solver="euler",
                 backend="numba", tracker=[ChannelMaskTracker(masks, FRAME, pde=eq)])


def test_tracker_without_pde_says_so(cell):
    eq = PorePressurePDE(cell, P_IN, diffusivity=D)
    with pytest.raises(ValueError, match="pde="):
        eq.solve(eq.initial_state(), t_range=FRAME, dt=FRAME / 400, solver="euler",
                 backend="numba", tracker=[ChannelMaskTracker(np.zeros((2,) + cell.shape, bool))])
