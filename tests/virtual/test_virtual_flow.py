"""Bead motion of the virtual experiment: Bingham law and bead-conserving compaction."""

import numpy as np
import pytest

from pde_granular.geometry import HeleShawCell
from pde_granular.references.steady import steady_pressure
from pde_granular.virtual.granular_flow import (
    advect_points,
    bingham_direction_field,
    bingham_velocity,
    compaction_step,
    extend_into_channel,
    interface_inflow,
    interpolate_field,
    pressure_gradient_with_channel,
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
def test_compaction_conserves_bead_mass_and_absorbs_channel_area(seed):
    old, new, rng = grown_masks(seed)
    p = steady_pressure(CELL, P_IN, new).data
    gx, gy = pressure_gradient_with_channel(p, new, DX, P_IN)
    w = bingham_direction_field(gx, gy, rng.uniform(0.2e6, 0.6e6, CELL.shape))
    rho = np.where(old, 0.0, rng.uniform(0.40, 0.48, CELL.shape))
    dt = 1e-3
    step = compaction_step(rho, old, new, w, DX, dt)
    area = DX * DX
    assert step.area_gained == pytest.approx(np.count_nonzero(new & ~old) * area)
    # bead mass conserved to round-off
    assert step.solid_fraction.sum() * area == pytest.approx(rho.sum() * area, rel=1e-13)
    assert np.all(step.solid_fraction >= 0)
    assert np.all(step.solid_fraction[new] == 0)
    # the interface flux of the velocity equals the channel area gained
    flux = interface_inflow(step.velocity, new, DX).sum() * dt
    assert flux == pytest.approx(step.area_gained, rel=1e-12)
    # and the discrete divergence of the displacement over the packing integrates to
    # minus that area (outer faces closed, interface faces one-sided)
    u = step.velocity * dt
    free = ~new
    ux = 0.5 * (u[0][:-1] + u[0][1:]) * (free[:-1] & free[1:])
    uy = 0.5 * (u[1][:, :-1] + u[1][:, 1:]) * (free[:, :-1] & free[:, 1:])
    div = np.zeros(CELL.shape)
    div[:-1] += ux * DX
    div[1:] -= ux * DX
    div[:, :-1] += uy * DX
    div[:, 1:] -= uy * DX
    div -= interface_inflow(u, new, DX)
    assert div[free].sum() == pytest.approx(-step.area_gained, rel=1e-12)
    assert step.mobility > 0
    assert np.all(step.velocity[:, new] == 0)


def test_no_growth_means_no_motion_and_growth_below_threshold_still_conserves():
    old, new, rng = grown_masks(0)
    rho = np.where(old, 0.0, 0.44)
    w = rng.normal(0, 1e5, (2,) + CELL.shape)
    still = compaction_step(rho, old, old, w, DX, 1e-3)
    assert still.mobility == 0 and not still.velocity.any()
    np.testing.assert_array_equal(still.solid_fraction, rho)
    frozen = compaction_step(rho, old, new, np.zeros_like(w), DX, 1e-3)
    assert frozen.mobility == 0
    assert frozen.solid_fraction.sum() == pytest.approx(rho.sum(), rel=1e-13)
    with pytest.raises(ValueError, match="only grows"):
        compaction_step(rho, new, old, w, DX, 1e-3)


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
