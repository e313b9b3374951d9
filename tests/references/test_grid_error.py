"""The run's own error estimate (eq:richardson) against errors known independently."""

from __future__ import annotations

import numpy as np
import pytest

from pde_granular import HeleShawCell, PorePressurePDE, analytic_pressure_1d
from pde_granular.references.grid_error import grid_error_estimate

D, P_IN, FRAME = 0.32, 2e5, 1e-3


def _run(cell, masks, edge_fractions=None):
    """Stored pressure of a run: frame k's mask held from t_k, stored at t_k."""
    eq = PorePressurePDE(cell, P_IN, D)
    state = eq.initial_state()
    out = []
    for k, mask in enumerate(masks):
        eq.set_channel_mask(mask, state, edge_fractions=edge_fractions)
        out.append(state.data.copy())
        state = eq.solve(state, t_range=(k * FRAME, (k + 1) * FRAME), solver="exponential",
                         tolerance=1e-10, tracker=None)
    return np.array(out)


def test_estimate_matches_the_exact_error_without_a_channel():
    cell = HeleShawCell(length=0.1, width=0.02, spacing=5e-3)
    masks = np.zeros((4,) + cell.shape, bool)
    pressure = _run(cell, masks)
    est = grid_error_estimate(cell, P_IN, pressure, masks, np.full(4, D), FRAME)
    exact = max(np.abs(pressure[k] - analytic_pressure_1d(cell.x[:, None], k * FRAME, cell.length,
                                                          D, P_IN)).max() for k in range(1, 4))
    # 2.53e-3 exact; the estimate 3.3e-3 errs on the safe side (at 1 ms the front is
    # 3.6 cells wide, short of the asymptotic range), the plain difference 2.5e-3
    assert exact / P_IN <= est["max"] <= 1.5 * exact / P_IN
    assert est["max_difference"] == pytest.approx(exact / P_IN, rel=0.1)
    assert est["analytic_max"] == pytest.approx(exact / P_IN, rel=1e-9)
    assert est["analytic_frames"] == 3 and est["source"] == "grid masks"


def test_estimate_sees_the_error_of_p_in_at_the_channel_cells_centres():
    """The former rule (θ = 1) is first order: its estimate is several times larger."""
    cell = HeleShawCell(length=0.1, width=0.04, spacing=5e-3)
    masks = np.zeros((5,) + cell.shape, bool)
    for k in range(5):
        masks[k, : 2 + k, 3:5] = True
    d = np.full(5, D)
    face = grid_error_estimate(cell, P_IN, _run(cell, masks), masks, d, FRAME)
    centre = grid_error_estimate(cell, P_IN, _run(cell, masks, 1.0), masks, d, FRAME)
    assert centre["rms"] >= 3 * face["rms"]
    assert "analytic_max" not in face
    with pytest.raises(ValueError, match="shape"):
        grid_error_estimate(cell, P_IN, np.zeros((1,) + cell.shape), masks[:1], d[:1], FRAME)


def test_corner_cells_of_a_finger_from_the_inlet():
    """A rectangular finger from the inlet has two re-entrant corners, at its tip.

    Where it meets the inlet (which carries p_in too) and along its straight sides
    there is none; the three free cells around each tip vertex are returned.
    """
    from pde_granular.references.grid_error import corner_cells

    mask = np.zeros((8, 6), bool)
    mask[:3, 2:4] = True  # x < 3 cells, 2 <= y < 4
    near = corner_cells(mask)
    expected = np.zeros_like(mask)
    for i, j in ((3, 1), (2, 1), (3, 2), (3, 3), (3, 4), (2, 4)):
        expected[i, j] = True
    np.testing.assert_array_equal(near, expected)
    # a finger along a sealed wall: the wall mirrors it, only the free tip corner counts
    wall = np.zeros((8, 6), bool)
    wall[:3, :2] = True
    assert set(zip(*np.nonzero(corner_cells(wall)))) == {(3, 1), (2, 2), (3, 2)}
    # two channel cells touching at a vertex only: that vertex is a corner twice over
    diag = np.zeros((8, 6), bool)
    diag[4, 2] = diag[5, 3] = True
    assert corner_cells(diag)[4, 3] and corner_cells(diag)[5, 2]


def test_corner_cells_see_the_corners_of_the_image_channel():
    """A pixel standing out of the channel's edge has corners the grid does not see.

    Grid of 2 × 2 pixels per cell, inlet strip two pixels deep (one grid column, no
    corner on the grid), and one pixel at x = 2, y = 12 standing out of it: its two
    free corners, (3, 13) and (3, 12) in pixels, are the centre of cell (1, 6) and a
    point on the face between cells (1, 5) and (1, 6). Those two cells are returned;
    the pixel's corners on the strip are not corners of the packing.
    """
    from pde_granular.references.grid_error import corner_cells

    image = np.zeros((20, 16), bool)            # [row = y, col = x]
    image[:, :2] = True
    image[12, 2] = True
    mask = np.zeros((8, 10), bool)              # [x, y]
    mask[0] = True
    assert not corner_cells(mask).any()
    near = corner_cells(mask, image)
    assert set(zip(*np.nonzero(near))) == {(1, 5), (1, 6)}
    # a pixel corner on a cell face between two free cells marks both; inside one, one
    image_mid = np.zeros((20, 16), bool)
    image_mid[:, :2] = True
    image_mid[9, 2] = True                      # corners (3, 9) and (3, 10)
    assert set(zip(*np.nonzero(corner_cells(mask, image_mid)))) == {(1, 4), (1, 5)}


def test_error_regions_split_what_they_say():
    from pde_granular.references.grid_error import corner_cells, error_regions

    mask = np.zeros((8, 6), bool)
    mask[:3, 2:4] = True
    near = corner_cells(mask)
    invaded = np.zeros_like(mask)
    invaded[5, 5] = True
    diff = np.full(mask.shape, 0.01)
    diff[mask] = 7.0                 # inside the channel: never read
    diff[3, 1] = -0.3                # a corner cell
    diff[5, 5] = 0.2                 # next to a new channel cell, beyond the corners
    diff[6, 0] = 0.05                # the largest settled one
    out = error_regions([diff], [mask], invaded=[invaded])
    free = ~mask
    assert out["max_corners"] == pytest.approx(0.3)
    assert out["max_beyond_corners"] == pytest.approx(0.2)
    assert out["max_invaded"] == pytest.approx(0.2)
    assert out["max_beyond_corners_settled"] == pytest.approx(0.05)
    assert out["max"] == pytest.approx(0.3)
    assert out["rms"] == pytest.approx(np.sqrt(np.mean(diff[free] ** 2)))
    assert out["corner_cells"] == int(near.sum()) == 6


def test_frames_of_the_analytic_check_have_no_channel_on_the_image_either():
    """A lining of the inlet thinner than half a cell leaves the grid mask empty but
    acts through the edge distances: those frames are no longer 1-D."""
    cell = HeleShawCell(length=0.1, width=0.02, spacing=5e-3, pixel_size=1e-3)
    masks = np.zeros((4,) + cell.shape, bool)
    image = np.zeros((4,) + cell.image_shape(), bool)
    image[2:, :, :2] = True  # 2 px of 5 per cell: the vote keeps the cells free
    assert not np.stack([cell.mask_from_image(m) for m in image]).any()
    pressure = _run(cell, masks)
    d = np.full(4, D)
    assert grid_error_estimate(cell, P_IN, pressure, masks, d, FRAME)["analytic_frames"] == 3
    lined = grid_error_estimate(cell, P_IN, pressure, masks, d, FRAME, image_masks=image)
    assert lined["analytic_frames"] == 1 and lined["source"] == "image"
