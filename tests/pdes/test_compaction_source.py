"""The compaction source with the absolute pressure and the flux form, against an
independent reference.

eq:airevolution reuses the P of eq:presseq, the absolute pressure: with
``ρ_f ∝ P_abs`` eq:densityeq gives the source ``−(P_abs/φ)∇·v``, i.e.
``−((p + P0)/φ)∇·v`` for the overpressure p, and ``(1/φ)∇·(φD∇p)`` for the diffusion.
The reference (``fv_reference``) is assembled face by face with ``scipy.sparse`` and
integrated exactly in time with ``expm_multiply`` on the augmented affine system.
"""

from __future__ import annotations

import numpy as np
import pytest
from pde import ScalarField

import fv_reference as ref
from pde_granular import HeleShawCell, PorePressurePDE
from pde_granular.material import ATMOSPHERIC_PRESSURE
from pde_granular.operators import apply_laplacian
import pde_granular.solvers  # noqa: F401 - registers solver="exponential"

P0 = ATMOSPHERIC_PRESSURE


def _rates(eq, pressure):
    """Compiled and numpy rates [Pa/s] of one pressure field."""
    state = ScalarField(eq.cell.grid, pressure)
    compiled = eq.make_pde_rhs(state, backend="numba")(state.data.copy(), 0.0)
    reference = eq.make_pde_rhs(state, backend="numpy")(state.data.copy(), 0.0)
    return compiled, reference


def test_source_of_the_issue_uses_the_absolute_pressure():
    """Linear 50 kPa profile, ∇·v = −2.5 1/s, φ = 0.38 (appendix A1's values).

    A linear profile meeting the face values has zero discrete Laplacian, so the rate
    is the source alone. At p = p_in/√3 (the profile's RMS) the source is
    (p + P0)·2.5/0.38 = 8.478e5 Pa/s; the overpressure-only form gave 1.899e5 Pa/s.
    """
    cell = HeleShawCell(length=0.1, width=4e-3, spacing=2e-3)
    x = cell.x
    p_in, phi, rate = 50e3, 0.38, 2.5
    v = np.zeros((2,) + cell.shape)
    v[0] = rate * (cell.length - x)[:, None]  # beads slow down towards the outlet
    eq = PorePressurePDE(cell, p_in, 0.32, velocity=v, advection=False, porosity=phi)
    assert eq.p0 == P0 == 1e5
    profile = p_in * (1 - x / cell.length)
    for got in _rates(eq, np.repeat(profile[:, None], 2, axis=1)):
        # the discrete Laplacian of the linear profile is zero up to round-off
        np.testing.assert_allclose(got[:, 0], (profile + P0) * rate / phi, rtol=1e-10)
        # both p and the rate are linear in x: interpolate to p = p_in/√3
        p_rms = p_in / np.sqrt(3)
        at_rms = np.interp(p_rms, profile[::-1], got[::-1, 0])
        assert at_rms == pytest.approx(8.478e5, rel=1e-4)
        assert at_rms - P0 * rate / phi == pytest.approx(1.899e5, rel=1e-3)
    # P0 is the keyword's: doubling it adds P0·∇·v/φ more
    eq2 = PorePressurePDE(cell, p_in, 0.32, velocity=v, advection=False, porosity=phi, p0=2e5)
    got2, _ = _rates(eq2, np.repeat(profile[:, None], 2, axis=1))
    np.testing.assert_allclose(got2[:, 0], (profile + 2e5) * rate / phi, rtol=1e-10)
    assert "(P+P0)" in eq.expression


def _paper_case(spacing=2e-3):
    """10 x 2 cm cell, a finger from the inlet, paper's peak compaction rate."""
    cell = HeleShawCell(length=0.1, width=0.02, spacing=spacing)
    nx, ny = cell.shape
    x = cell.x[:, None] + 0 * cell.y[None, :]
    y = 0 * cell.x[:, None] + cell.y[None, :]
    v = np.zeros((2, nx, ny))
    v[0] = 2.5 * (cell.length - x)  # up to 0.25 m/s, ∇·v = −2.5 1/s exactly
    v[1] = 0.05 * np.sin(np.pi * y / cell.width)  # a transverse part; ∂v_y/∂y added below
    mask = np.zeros((nx, ny), bool)
    mask[: nx // 5, ny // 2 - 1 : ny // 2 + 1] = True
    return cell, v, mask


def test_solvers_match_the_independent_reference():
    """Diffusion, upwind advection, absolute source and a channel, 20 ms from rest.

    Measured: exponential 8.4e-11 p_in, euler (dt = 1 µs) 1.9e-7 p_in from the
    reference; the overpressure-only source would be 4.2e-2 p_in away.
    """
    p_in, d, phi, t_end = 50e3, 0.32, 0.38, 20e-3
    cell, v, mask = _paper_case()
    nx, ny = cell.shape
    dx, dy = cell.spacings
    eq = PorePressurePDE(cell, p_in, d, velocity=v, porosity=phi, channel_mask=mask)
    # the reference gets ∇·v from the velocity the same way any user would: the
    # exact ∂v_x/∂x = −2.5 plus the centred ∂v_y/∂y the PDE also sees
    div = -2.5 + np.gradient(v[1], dy, axis=1)
    start = np.where(mask, p_in, 0.0)
    common = dict(p_in=p_in, diffusivity=d, porosity=phi, mask=mask, velocity=v, divergence=div)
    exact = ref.evolve(*ref.assemble(nx, ny, dx, dy, **common), start, t_end)
    p_only = ref.evolve(*ref.assemble(nx, ny, dx, dy, absolute=False, **common), start, t_end)
    assert np.abs(exact - p_only).max() > 2e-2 * p_in  # the absolute term matters here

    expo = eq.solve(eq.initial_state(), t_range=t_end, solver="exponential",
                    tolerance=1e-8, tracker=None)
    euler = eq.solve(eq.initial_state(), t_range=t_end, dt=1e-6, solver="euler",
                     backend="numba", tracker=None)
    for result in (expo.data, euler.data):
        assert np.abs(result - exact).max() <= 2e-3 * p_in
        assert np.abs(result - p_only).max() > 2e-2 * p_in
    assert np.abs(expo.data - exact).max() <= 1e-8 * p_in


@pytest.mark.parametrize("method", ["auto", "uniformization"])
def test_exponential_solver_follows_a_sink_below_atmospheric(method):
    """Dilation (∇·v = +50 1/s) drains the gas: P falls below 0 towards −P0.

    The forcing −(P0/φ)∇·v is constant in time and is propagated exactly with the
    boundary values; the projection may not cut P at 0 any more.
    """
    cell = HeleShawCell(length=0.1, width=0.02, spacing=4e-3)
    nx, ny = cell.shape
    dx, dy = cell.spacings
    x = cell.x[:, None] + 0 * cell.y[None, :]
    v = np.zeros((2, nx, ny))
    v[0] = 50.0 * x
    p_in, d, phi, t_end = 50e3, 0.32, 0.38, 5e-3
    eq = PorePressurePDE(cell, p_in, d, velocity=v, porosity=phi, advection=False)
    assert eq.invariant_bounds(0.0, 0.0) == (-P0, p_in)
    a_mat, b = ref.assemble(nx, ny, dx, dy, p_in=p_in, diffusivity=d, porosity=phi,
                            divergence=np.full((nx, ny), 50.0))
    exact = ref.evolve(a_mat, b, np.zeros((nx, ny)), t_end)
    assert exact.min() < -0.1 * p_in
    result, info = eq.solve(eq.initial_state(), t_range=t_end, solver="exponential",
                            tolerance=1e-7, method=method, tracker=None, ret_info=True)
    assert np.abs(result.data - exact).max() <= 1e-7 * p_in
    assert info["solver"]["clipped_max"] == 0.0


def test_invariant_bounds_follow_the_sign_of_the_divergence():
    cell = HeleShawCell(length=0.02, width=0.01, spacing=2e-3)
    x = cell.x[:, None] + 0 * cell.y[None, :]
    plain = PorePressurePDE(cell, 1e4, 0.3)
    assert plain.invariant_bounds(-5.0, 2e4) == (-5.0, 2e4)
    v = np.zeros((2,) + cell.shape)
    v[0] = -3.0 * x  # compaction everywhere: only a lower bound
    eq = PorePressurePDE(cell, 1e4, 0.3, velocity=v)
    assert eq.invariant_bounds(0.0, 1e4) == (0.0, np.inf)
    v[0] = 3.0 * x * (x - 0.01)  # compacts near the inlet, dilates near the outlet
    eq.set_velocity(v)
    assert eq.invariant_bounds(0.0, 1e4) == (-P0, np.inf)
    assert eq.invariant_bounds(-2 * P0, 1e4) == (-np.inf, np.inf)


def test_flux_form_has_one_over_phi_outside_the_divergence():
    """Random D and φ fields, mask and velocity: rates equal the reference's A p + b.

    The form with 1/φ inside the divergence, ∇·(D∇p), differs from it by a large
    fraction of the rate, so the comparison can tell the two apart.
    """
    rng = np.random.default_rng(7)
    cell = HeleShawCell(length=0.04, width=0.02, spacing=(2e-3, 2.5e-3))
    nx, ny = cell.shape
    dx, dy = cell.spacings
    d = rng.uniform(0.05, 0.4, (nx, ny))
    phi = rng.uniform(0.3, 0.7, (nx, ny))
    v = rng.normal(0, 1.0, (2, nx, ny))
    mask = rng.random((nx, ny)) < 0.15
    p_in = 1e5
    pressure = np.where(mask, p_in, rng.uniform(-0.2 * p_in, p_in, (nx, ny)))
    eq = PorePressurePDE(cell, p_in, d, porosity=phi, velocity=v, channel_mask=mask)
    assert eq.terms == ("diffusion", "advection", "compaction")
    np.testing.assert_array_equal(eq.porosity_field, phi)
    a_mat, b = ref.assemble(nx, ny, dx, dy, p_in=p_in, diffusivity=d, porosity=phi, mask=mask,
                            velocity=v, divergence=eq._divergence)
    expected = (a_mat @ pressure.ravel() + b).reshape(nx, ny)
    scale = np.abs(expected).max()
    for got in _rates(eq, pressure):
        np.testing.assert_allclose(got, expected, rtol=1e-11, atol=1e-11 * scale)
    # diffusion alone against ∇·(D∇p) (1/φ inside): not the same equation
    diff_only = PorePressurePDE(cell, p_in, d, porosity=phi, channel_mask=mask)
    flux_form, _ = _rates(diff_only, pressure)
    inside = apply_laplacian(pressure, cell, mask, d, p_in, 0.0)
    assert np.abs(flux_form - inside).max() > 0.05 * np.abs(inside).max()
    # with a uniform φ the two forms coincide
    uniform = PorePressurePDE(cell, p_in, d, porosity=0.45, channel_mask=mask)
    np.testing.assert_allclose(_rates(uniform, pressure)[0], inside, rtol=1e-11,
                               atol=1e-11 * np.abs(inside).max())


def test_porosity_field_updates_and_refusals():
    cell = HeleShawCell(length=0.02, width=0.01, spacing=2e-3)
    rng = np.random.default_rng(8)
    phi = rng.uniform(0.35, 0.6, cell.shape)
    eq = PorePressurePDE(cell, 1e5, None, porosity=phi)  # D from Carman–Kozeny per cell
    from pde_granular.material import diffusivity

    np.testing.assert_allclose(eq.diffusivity_field, diffusivity(phi))
    assert eq.porosity == pytest.approx(phi.mean())
    eq.set_porosity(phi[::-1])
    np.testing.assert_allclose(eq.diffusivity_field, diffusivity(phi[::-1]))
    uniform = PorePressurePDE(cell, 1e5, 0.3)
    with pytest.raises(ValueError, match="uniform porosity"):
        uniform.set_porosity(phi)
    scalar_d = PorePressurePDE(cell, 1e5, 0.3, porosity=phi)
    with pytest.raises(ValueError, match="update_diffusivity"):
        scalar_d.set_porosity(phi)
    scalar_d.set_porosity(phi, update_diffusivity=False)
    with pytest.raises(ValueError, match="porosity"):
        PorePressurePDE(cell, 1e5, 0.3, porosity=np.full(cell.shape, 1.2))
    with pytest.raises(ValueError, match="shape"):
        PorePressurePDE(cell, 1e5, 0.3, porosity=np.full((3, 3), 0.5))
