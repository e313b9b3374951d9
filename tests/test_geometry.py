import numpy as np
import pytest

from pde_granular import HeleShawCell


def test_paper_cell_grid():
    cell = HeleShawCell()
    assert cell.shape == (350, 160)
    np.testing.assert_allclose(cell.x[:2], [1e-3, 3e-3])
    assert cell.grid.axes_bounds[0] == (0.0, 0.7)


def test_non_square_spacing():
    cell = HeleShawCell(length=0.1, width=0.04, spacing=(5e-3, 2e-3))
    assert cell.shape == (20, 20)
    assert cell.spacings == (5e-3, 2e-3)


def test_spacing_must_divide_the_cell():
    with pytest.raises(ValueError, match="length"):
        HeleShawCell(length=0.7, width=0.32, spacing=3e-3)


@pytest.mark.parametrize("kw", [{"length": -1}, {"width": 0}, {"spacing": np.nan}])
def test_bad_geometry(kw):
    with pytest.raises(ValueError):
        HeleShawCell(**kw)


def test_mask_from_image_by_area_fraction():
    cell = HeleShawCell(length=0.1, width=0.04, spacing=1e-2)  # 10 x 4 cells
    img = np.zeros((40, 100), dtype=bool)  # 1 mm pixels, [y, x]
    img[:, :25] = True  # first 2.5 cells in x
    img[:20, 25:30] = True  # half of the 3rd cell's area on one side
    mask = cell.mask_from_image(img)
    assert mask.shape == (10, 4)
    assert mask[:2].all()
    # third cell: 50 % in rows 0-1 (y < 2 cm), 25 % + 25 % = 50 % elsewhere -> all True
    assert mask[2].all()
    assert not mask[3:].any()


@pytest.mark.parametrize("pixel_size", [0.7e-3, 1e-3, 1.9e-3])
def test_drawn_masks_map_back_exactly_at_fractional_pixels_per_cell(pixel_size):
    # the paper's 2 mm grid filmed at 0.7 mm/px holds 2.86 px per cell: one-cell
    # islands must survive grid -> pixels (centre rule) -> grid
    from pde_granular.virtual.render import ImageGeometry, channel_mask_image

    cell = HeleShawCell(length=0.2, width=0.1, spacing=2e-3, pixel_size=pixel_size)
    geometry = ImageGeometry(cell)
    rng = np.random.default_rng(5)
    for _ in range(5):
        mask = rng.random(cell.shape) < 0.5  # many isolated cells and holes
        image = channel_mask_image(mask, geometry)
        np.testing.assert_array_equal(cell.mask_from_image(image), mask)


def test_mask_from_coarse_image_by_area_fraction():
    cell = HeleShawCell(length=0.1, width=0.04, spacing=5e-3)  # 20 x 8 cells
    img = np.zeros((4, 10), dtype=bool)  # 1 cm pixels: each covers 2 x 2 cells
    img[:, :3] = True
    mask = cell.mask_from_image(img)
    assert mask[:6].all() and not mask[6:].any()


def test_mask_from_image_rejects_non_boolean():
    cell = HeleShawCell(length=0.1, width=0.04, spacing=1e-2)
    with pytest.raises(TypeError, match="boolean"):
        cell.mask_from_image(np.zeros((4, 10)))


def test_pixel_cell_round_trip():
    cell = HeleShawCell()
    x, y = cell.pixel_to_cell([0, 10], [5, 7])
    col, row = cell.cell_to_pixel(x, y)
    np.testing.assert_allclose(col, [0, 10])
    np.testing.assert_allclose(row, [5, 7])
