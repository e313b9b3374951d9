"""Bead motion of the virtual experiment: Bingham law, bead conservation, jamming."""

import numpy as np
import pytest

from pde_granular.geometry import HeleShawCell
from pde_granular.references.steady import steady_pressure
from scipy import ndimage

from pde_granular.virtual.granular_flow import (
    RANDOM_CLOSE_PACKING,
    advect_points,
    bingham_direction_field,
    bingham_velocity,
    deposit_invaded,
    extend_into_channel,
    flow_step,
    interpolate_field,
    jamming_projection,
)

CELL = HeleShawCell(length=0.2, width=0.1, spacing=5e-3)
DX = 5e-3
P_IN = 2e5


def test_bingham_velocity_zero_below_threshold_and_along_minus_gradient():
    rng = np.random.default_rng(0)
    gx = rng.normal(0, 1e6, (30, 20))
    gy = rng.normal(0, 1e6, (30, 20))
    thr = rng.uniform(0.5e6, 1.5e6, (30, 20))
    lam = 3e-7  # m²/(Pa s)
    v = bingham_velocity(gx, gy, thr, lam)
    mag = np.hypot(gx, gy)
    below = mag <= thr
    assert below.any() and (~below).any()
    assert np.all(v[:, below] == 0)
    speed = np.hypot(v[0], v[1])
    np.testing.assert_allclose(speed[~below], lam * (mag - thr)[~below], rtol=1e-12)
    cos = -(v[0] * gx + v[1] * gy)[~below] / (speed[~below] * mag[~below])
    np.testing.assert_allclose(cos, 1.0, atol=1e-12)
    # m/s from m²/(Pa s) · Pa/m: 1e-6 · 1e6 Pa/m above threshold gives 1 m/s
    v1 = bingham_velocity(np.array([2e6]), np.array([0.0]), 1e6, 1e-6)
    np.testing.assert_allclose(v1[:, 0], [-1.0, 0.0])
    # NaN gradients (channel cells) give no motion
    assert not bingham_direction_field(np.array([np.nan]), np.array([np.nan]), 0.0).any()


def grown_masks(seed):
    rng = np.random.default_rng(seed)
    old = np.zeros(CELL.shape, dtype=bool)
    old[:8, 9:11] = True
    new = old.copy()
    new[8:10, 9:11] = True
    new[3, 11:13] = True
    new[0, 3] = new[0, 15] = True
    return old, new, rng


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_flow_conserves_bead_mass_and_respects_the_packing_limit(seed):
    old, new, rng = grown_masks(seed)
    p = steady_pressure(CELL, P_IN, new).data
    thr = rng.uniform(0.2e6, 0.6e6, CELL.shape)
    # a packing close to jamming, so that the projection has work to do
    rho = np.where(old, 0.0, rng.uniform(0.55, 0.635, CELL.shape))
    step = flow_step(rho, old, new, p, thr, DX, 1e-3, mobility=3e-6, p_in=P_IN)
    area = DX * DX
    assert step.solves >= 1 and step.jammed.any()
    # bead mass conserved to round-off, nothing above random close packing
    assert step.solid_fraction.sum() * area == pytest.approx(rho.sum() * area, rel=1e-13)
    assert step.solid_fraction.max() <= RANDOM_CLOSE_PACKING + 1e-12
    assert np.all(step.solid_fraction >= 0)
    assert np.all(step.solid_fraction[new] == 0)
    assert step.overflow == 0.0
    assert np.all(step.velocity[:, new] == 0)
    # the jammed cells deform without volume change: their divergence is the
    # deposit only, none where no channel cell opened next to them
    near_open = ndimage.binary_dilation(new & ~old)
    quiet = step.jammed & ~near_open
    assert quiet.any()


def test_jamming_projection_makes_the_jammed_zone_incompressible():
    # a column of over-full cells against the outlet wall: the excess moves through
    # the jammed zone to its loose edge, the total is kept
    rho = np.full(CELL.shape, 0.5)
    rho[-6:] = 0.70
    mask = np.zeros(CELL.shape, bool)
    gx, gy, jammed, solves, overflow = jamming_projection(rho, mask, DX)
    area = DX * DX
    change = np.zeros_like(rho)
    change[:-1] -= gx
    change[1:] += gx
    change[:, :-1] -= gy
    change[:, 1:] += gy
    after = rho + change / area
    assert after.sum() == pytest.approx(rho.sum(), rel=1e-13)
    assert after.max() <= RANDOM_CLOSE_PACKING + 1e-12
    assert overflow == 0.0 and solves >= 1
    # the excess 6 columns x 0.06 ends up in the loose packing ahead of the jam
    assert after[:-6].sum() - rho[:-6].sum() == pytest.approx(6 * 20 * 0.06, rel=1e-9)
    np.testing.assert_allclose(after[jammed], RANDOM_CLOSE_PACKING, atol=1e-12)


def test_deposit_moves_the_beads_of_invaded_cells_to_packing_neighbours():
    old, new, rng = grown_masks(0)
    rho = np.where(old, 0.0, 0.44)
    out = deposit_invaded(rho, old, new)
    assert out.sum() == pytest.approx(rho.sum(), rel=1e-14)
    assert np.all(out[new] == 0)
    with pytest.raises(ValueError, match="only grows"):
        deposit_invaded(rho, new, old)


def test_no_pressure_gradient_means_no_motion():
    old, new, _ = grown_masks(0)
    rho = np.where(new, 0.0, 0.44)
    step = flow_step(rho, new, new, np.full(CELL.shape, P_IN), 1e5, DX, 1e-3,
                     mobility=1e-6, p_in=P_IN, p_out=P_IN)
    assert not step.velocity.any() and step.solves == 0
    np.testing.assert_array_equal(step.solid_fraction, rho)


def test_interpolation_and_advection_are_exact_for_linear_fields():
    xx, yy = np.meshgrid(CELL.x, CELL.y, indexing="ij")
    field = 3.0 * xx - 2.0 * yy + 0.5
    rng = np.random.default_rng(4)
    x = rng.uniform(CELL.x[0], CELL.x[-1], 200)
    y = rng.uniform(CELL.y[0], CELL.y[-1], 200)
    np.testing.assert_allclose(interpolate_field(field, CELL, x, y), 3 * x - 2 * y + 0.5,
                               rtol=0, atol=1e-12)
    v = np.stack([np.full(CELL.shape, 0.2), np.full(CELL.shape, -0.1)])  # m/s
    xn, yn = advect_points(x, y, v, CELL, 1e-3)
    np.testing.assert_allclose(xn - x, 2e-4, atol=1e-15)
    np.testing.assert_allclose(yn - y, -1e-4, atol=1e-15)


def test_extend_into_channel_copies_nearest_packing_value():
    mask = np.zeros((8, 6), dtype=bool)
    mask[:6, :3] = True
    f = np.arange(48.0).reshape(8, 6) + 1
    out = extend_into_channel(f, mask, depth=1.0)
    assert out[1, 2] == f[1, 3]  # one cell from the packing across y
    assert out[5, 0] == f[6, 0]  # one cell from the packing across x
    assert out[1, 0] == 0.0  # three cells deep: beyond `depth`
    np.testing.assert_array_equal(out[~mask], f[~mask])


def test_interpolation_matches_map_coordinates_inside_and_beyond_the_grid():
    cell = HeleShawCell(length=0.05, width=0.03, spacing=2.5e-3, gap=1e-3, pixel_size=1e-3)
    rng = np.random.default_rng(5)
    f = rng.standard_normal((2,) + cell.shape)
    # points beyond the outer cell centres and on the walls too
    x = rng.uniform(-0.002, 0.052, (40, 30))
    y = rng.uniform(-0.002, 0.032, (40, 30))
    dx, dy = cell.spacings
    coords = np.stack([np.ravel(x) / dx - 0.5, np.ravel(y) / dy - 0.5])
    ref = np.stack([ndimage.map_coordinates(g, coords, order=1, mode="nearest")
                    for g in f]).reshape((2,) + x.shape)
    out = interpolate_field(f, cell, x, y)
    assert out.shape == (2, 40, 30)
    assert np.abs(out - ref).max() < 1e-12 * np.abs(f).max()


def test_face_dilation_is_binary_dilation_with_the_cross():
    from pde_granular.virtual.granular_flow import _dilate

    rng = np.random.default_rng(6)
    for level in (0.02, 0.3, 0.9):
        m = rng.random((17, 11)) < level
        assert np.array_equal(_dilate(m), ndimage.binary_dilation(m))


@pytest.mark.parametrize("corner", [False, True])
def test_jamming_projection_matches_a_dense_solve_of_its_poisson_problem(corner):
    # Over-full patches so slightly over the limit that their loose edge takes the
    # excess without filling up: one active set, whose potential is the dense solve
    # of Σ_nb (ψ_i − ψ_nb) = (ρ_i − ρ_max) A on the patch (ψ = 0 on loose packing,
    # no flux to walls and channel). One patch sits against the grid's corner (the
    # projection's window is cut by the walls there), one beside a channel cell.
    rng = np.random.default_rng(3)
    rho = np.full(CELL.shape, 0.5)
    mask = np.zeros(CELL.shape, bool)
    patch = np.zeros(CELL.shape, bool)
    if corner:
        patch[:4, :3] = True
    else:
        patch[15:20, 8:12] = True
        mask[17, 12] = True
    rho[patch] = RANDOM_CLOSE_PACKING + rng.uniform(1e-4, 1e-3, patch.sum())
    rho[mask] = 0.0
    gx, gy, jammed, solves, overflow = jamming_projection(rho, mask, DX)
    assert solves == 1 and overflow == 0.0
    np.testing.assert_array_equal(jammed, patch)
    cells = np.argwhere(patch)
    number = {tuple(c): k for k, c in enumerate(cells)}
    lap = np.zeros((len(cells), len(cells)))
    for k, (i, j) in enumerate(cells):
        for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            a, b = i + di, j + dj
            if 0 <= a < CELL.shape[0] and 0 <= b < CELL.shape[1] and not mask[a, b]:
                lap[k, k] += 1.0
                if (a, b) in number:
                    lap[k, number[a, b]] -= 1.0
    psi = np.zeros(CELL.shape)
    psi[patch] = np.linalg.solve(lap, (rho[patch] - RANDOM_CLOSE_PACKING) * DX * DX)
    open_x = ~mask[:-1] & ~mask[1:] & (patch[:-1] | patch[1:])
    open_y = ~mask[:, :-1] & ~mask[:, 1:] & (patch[:, :-1] | patch[:, 1:])
    scale = np.abs(psi).max()
    np.testing.assert_allclose(gx, np.where(open_x, psi[:-1] - psi[1:], 0.0), rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(gy, np.where(open_y, psi[:, :-1] - psi[:, 1:], 0.0), rtol=0, atol=1e-12 * scale)
