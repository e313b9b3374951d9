"""PorePressurePDE against independent references: py-pde operators, the analytic
1-D series, and the numpy form of its own stencil."""

import time

import numpy as np
import pytest
from pde import MemoryStorage, ScalarField

from pde_granular import HeleShawCell, PorePressurePDE, analytic_pressure_1d

D = 0.32
P_IN = 1e5


@pytest.fixture
def small_cell():
    return HeleShawCell(length=0.1, width=0.04, spacing=(5e-3, 4e-3))


def _random_state(cell, rng):
    return ScalarField(cell.grid, rng.uniform(0, P_IN, cell.shape))


def test_rate_equals_pypde_laplacian_without_mask(small_cell):
    rng = np.random.default_rng(1)
    eq = PorePressurePDE(small_cell, P_IN, diffusivity=D)
    state = _random_state(small_cell, rng)
    expected = D * state.laplace(bc=eq.bc).data
    rate = eq.make_pde_rhs(state, backend="numba")(state.data, 0.0)
    np.testing.assert_allclose(rate, expected, rtol=1e-12, atol=1e-12 * np.abs(expected).max())


@pytest.mark.parametrize(
    "options",
    [
        {"diffusivity": D},
        {"diffusivity": "field"},
        {"diffusivity": D, "nonlinear": True},
        {"diffusivity": D, "velocity": "random", "porosity": 0.5},
        {"diffusivity": D, "velocity": "random", "porosity": 0.5, "compaction": False},
    ],
)
def test_compiled_rate_equals_numpy_rate_with_mask(small_cell, options):
    rng = np.random.default_rng(2)
    options = dict(options)
    if options["diffusivity"] == "field":
        options["diffusivity"] = rng.uniform(0.1, 0.4, small_cell.shape)
    if options.get("velocity") == "random":
        options["velocity"] = rng.normal(0, 2.0, (2,) + small_cell.shape)
    mask = rng.random(small_cell.shape) < 0.15
    eq = PorePressurePDE(small_cell, P_IN, channel_mask=mask, **options)
    state = _random_state(small_cell, rng)
    numpy_rate = eq.make_pde_rhs(state, backend="numpy")(state.data.copy(), 0.0)
    numba_rate = eq.make_pde_rhs(state, backend="numba")(state.data.copy(), 0.0)
    np.testing.assert_allclose(numba_rate, numpy_rate, rtol=1e-12, atol=1e-9)
    assert np.all(numba_rate[mask] == 0)


def test_field_diffusivity_constant_equals_uniform(small_cell):
    rng = np.random.default_rng(3)
    state = _random_state(small_cell, rng)
    uni = PorePressurePDE(small_cell, P_IN, diffusivity=D)
    fld = PorePressurePDE(small_cell, P_IN, diffusivity=np.full(small_cell.shape, D))
    r1 = uni.make_pde_rhs(state, backend="numba")(state.data, 0)
    r2 = fld.make_pde_rhs(state, backend="numba")(state.data, 0)
    np.testing.assert_allclose(r1, r2, rtol=1e-12, atol=1e-6)


def test_nonlinear_form_against_direct_flux_evaluation(small_cell):
    """eq:presseq: ∂P/∂t = (D/P0) ∇·((P + P0)∇P), checked on a 1-D quadratic."""
    cell = HeleShawCell(length=0.1, width=5e-3, spacing=5e-3)
    eq = PorePressurePDE(cell, P_IN, diffusivity=D, nonlinear=True)
    x = cell.x
    # a profile that meets the face values exactly: P(0) = p_in, P(L) = 0
    profile = P_IN * (1 - x / cell.length) ** 2
    state = ScalarField(cell.grid, profile[:, None])
    rate = eq.make_pde_rhs(state, backend="numba")(state.data, 0)[:, 0]
    # finite-volume fluxes with P_abs at faces, written out independently
    faces = np.concatenate([[P_IN], 0.5 * (profile[1:] + profile[:-1]), [0.0]])
    centres = np.concatenate([[P_IN], profile, [0.0]])
    dist = np.concatenate([[cell.spacings[0] / 2], np.full(len(x) - 1, cell.spacings[0]), [cell.spacings[0] / 2]])
    flux = D / eq.p0 * (faces + eq.p0) * np.diff(centres) / dist
    expected = np.diff(flux) / cell.spacings[0]
    np.testing.assert_allclose(rate, expected, rtol=1e-10)


def test_terms_follow_the_scene(small_cell):
    plain = PorePressurePDE(small_cell, P_IN, diffusivity=D)
    assert plain.terms == ("diffusion",)
    full = PorePressurePDE(small_cell, P_IN, diffusivity=D, velocity=np.zeros((2,) + small_cell.shape))
    assert full.terms == ("diffusion", "advection", "compaction")
    assert PorePressurePDE(small_cell, P_IN, diffusivity=D, nonlinear=True).terms == ("nonlinear diffusion",)
    # without velocity the compiled rate is the bare diffusion stencil
    kernel = plain.make_rate_kernel()
    assert "uniform_diffusion" in kernel.py_func.__qualname__
    with pytest.raises(ValueError, match="without a velocity"):
        plain.set_velocity(np.zeros((2,) + small_cell.shape))


def test_rate_without_velocity_costs_less():
    """Timing ratio in one run: the pure-diffusion rate skips the transport loop."""
    cell = HeleShawCell(length=0.24, width=0.2, spacing=2e-3)  # serial kernels, quick to compile
    rng = np.random.default_rng(4)
    state = _random_state(cell, rng)
    plain = PorePressurePDE(cell, P_IN, diffusivity=D).make_rate_kernel()
    full = PorePressurePDE(
        cell, P_IN, diffusivity=D, velocity=rng.normal(size=(2,) + cell.shape)
    ).make_rate_kernel()
    out = np.empty(cell.shape)
    plain(state.data, out), full(state.data, out)  # compile

    def best(kernel):
        times = []
        for _ in range(30):
            t0 = time.perf_counter()
            for _ in range(10):
                kernel(state.data, out)
            times.append(time.perf_counter() - t0)
        return min(times)

    assert best(plain) < 0.9 * best(full)


def test_auto_backend_is_numba(small_cell):
    eq = PorePressurePDE(small_cell, P_IN, diffusivity=D)
    assert eq.determine_backend(eq.initial_state(), "auto").name == "numba"


def test_mask_changes_are_read_live_without_recompiling(small_cell):
    eq = PorePressurePDE(small_cell, P_IN, diffusivity=D)
    kernel = eq.make_rate_kernel()
    state = np.zeros(small_cell.shape)
    out = np.empty_like(state)
    kernel(state, out)
    n_signatures = len(kernel.signatures)
    rng = np.random.default_rng(5)
    for _ in range(100):
        mask = rng.random(small_cell.shape) < 0.3
        eq.set_channel_mask(mask)
        kernel(state, out)
        expected = eq.evolution_rate(ScalarField(small_cell.grid, state)).data
        np.testing.assert_allclose(out, expected, rtol=1e-12, atol=1e-6)
    assert len(kernel.signatures) == n_signatures
    assert eq.compilations == 1
    assert eq.mask_updates == 100


def test_diffusivity_and_porosity_updates_are_live(small_cell):
    eq = PorePressurePDE(small_cell, P_IN, porosity=0.56)
    assert eq.diffusivity_value == pytest.approx(0.318, rel=1e-2)
    kernel = eq.make_rate_kernel()
    state = _random_state(small_cell, np.random.default_rng(6)).data
    out1, out2 = np.empty_like(state), np.empty_like(state)
    kernel(state, out1)
    eq.set_porosity(0.38)
    kernel(state, out2)
    np.testing.assert_allclose(out2, out1 * eq.diffusivity_value / 0.3181995748545223, rtol=1e-12, atol=1e-6)


def _solve_1d(dx, alpha=0.2):
    cell = HeleShawCell(length=0.7, width=dx, spacing=dx)
    eq = PorePressurePDE(cell, P_IN, diffusivity=D)
    dt = 1e-3 / round(1e-3 / (alpha * dx**2 / D))
    storage = MemoryStorage()
    times = [1e-3, 1e-2, 1e-1, 1.0]
    eq.solve(eq.initial_state(), t_range=1.0, dt=dt, solver="euler", backend="numba",
             tracker=[storage.tracker(times)])
    errors = []
    for t, field in zip(storage.times, storage.data):
        exact = analytic_pressure_1d(cell.x, t, cell.length, D, P_IN)
        errors.append(np.abs(field.mean(axis=1) - exact).max() / P_IN)
    return np.array(errors)


def test_matches_analytic_solution_with_second_order_convergence():
    # Δx = 2 mm, the paper's grid: measured error 2.4e-4 p_in at 1 ms, falling
    # with the profile's curvature at later times
    assert np.all(_solve_1d(2e-3) < 3e-4)
    e7, e35, e2 = (_solve_1d(dx) for dx in (7e-3, 3.5e-3, 1.75e-3))
    for coarse, fine in ((e7, e35), (e35, e2)):
        ratio = coarse / fine
        assert np.all((ratio > 3.0) & (ratio < 4.5)), ratio


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"p_in": 0.0}, "p_in"),
        ({"p_in": -5.0}, "p_in"),
        ({"diffusivity": np.nan}, "diffusivity"),
        ({"diffusivity": -1.0}, "diffusivity"),
        ({"diffusivity": None, "porosity": 1.2}, "porosity"),
        ({"diffusivity": None, "porosity": 0.0}, "porosity"),
    ],
)
def test_bad_parameters(small_cell, kwargs, match):
    args = {"p_in": P_IN, "diffusivity": D, **kwargs}
    with pytest.raises(ValueError, match=match):
        PorePressurePDE(small_cell, **args)


def test_bad_diffusivity_field(small_cell):
    field = np.full(small_cell.shape, D)
    field[3, 2] = np.nan
    with pytest.raises(ValueError, match="diffusivity"):
        PorePressurePDE(small_cell, P_IN, diffusivity=field)
    with pytest.raises(ValueError, match="shape"):
        PorePressurePDE(small_cell, P_IN, diffusivity=np.ones((3, 3)))


def test_bad_masks(small_cell):
    eq = PorePressurePDE(small_cell, P_IN, diffusivity=D)
    with pytest.raises(ValueError, match="shape"):
        eq.set_channel_mask(np.zeros((3, 4), dtype=bool))
    with pytest.raises(TypeError, match="boolean"):
        eq.set_channel_mask(np.zeros(small_cell.shape))


def test_bad_state_grid(small_cell):
    eq = PorePressurePDE(small_cell, P_IN, diffusivity=D)
    other = HeleShawCell(length=0.2, width=0.04, spacing=5e-3)
    with pytest.raises(ValueError, match="grid shape"):
        eq.evolution_rate(ScalarField(other.grid, 0.0))


def _nonlinear_steady_error(dx, p_in=250e3):
    cell = HeleShawCell(length=0.1, width=dx, spacing=dx)
    eq = PorePressurePDE(cell, p_in, diffusivity=D, nonlinear=True)
    dt = 1e-3 / np.ceil(1e-3 / (1.8 / eq.stiffness()))
    state = eq.solve(eq.initial_state(), t_range=0.3, dt=dt, solver="euler", backend="numba",
                     tracker=None)
    x, p0 = cell.x, eq.p0
    exact = np.sqrt((p_in + p0) ** 2 * (1 - x / cell.length) + p0**2 * x / cell.length) - p0
    linear = p_in * (1 - x / cell.length)
    return np.abs(state.data[:, 0] - exact).max() / p_in, np.abs(linear - exact).max() / p_in


def test_nonlinear_steady_state_is_the_ideal_gas_profile():
    """Steady eq:presseq in 1-D: (P + P0)² varies linearly between the faces.

    Measured: 3.4e-3, 9.1e-4 p_in at Δx = 5, 2.5 mm (second order); the linearised
    profile is 17 % of p_in away, since P_abs varies 3.5x across the cell.
    """
    coarse, gap = _nonlinear_steady_error(5e-3)
    fine, _ = _nonlinear_steady_error(2.5e-3)
    assert fine < 1.5e-3
    assert 3.0 < coarse / fine < 4.5
    assert gap > 0.1
