"""Reference solutions: Crank–Nicolson against the analytic solution, steady and Jacobi."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pde_granular.geometry import HeleShawCell
from pde_granular.operators import laplacian_system
from pde_granular.references.analytic import analytic_pressure_1d
from pde_granular.references.crank_nicolson import (
    crank_nicolson_reference,
    crank_nicolson_steps,
    iter_crank_nicolson,
)
from pde_granular.references.steady import jacobi_relaxation, steady_pressure

D_PAPER = 0.32  # m²/s, initial diffusivity of the paper (φ = 0.56)


def _strip(spacing: float, length: float = 0.7) -> HeleShawCell:
    """A cell two cells wide: without a mask the problem is the 1-D one of eq:analytic."""
    return HeleShawCell(length=length, width=2 * spacing, spacing=spacing)


def _no_mask(cell: HeleShawCell, n_frames: int = 1) -> np.ndarray:
    return np.zeros((n_frames,) + cell.shape, dtype=bool)


def _profile_error(cell, pressure, t, diffusivity=D_PAPER, p_in=1.0) -> float:
    exact = analytic_pressure_1d(cell.x, t, cell.length, diffusivity, p_in)
    return float(np.abs(pressure.mean(axis=1) - exact).max() / p_in)


# -- Crank–Nicolson --------------------------------------------------------------------


def test_paper_step_counts():
    """α = 1/2 on 2 mm gives the paper's Δt range: 6.25 µs at D = 3.2e5 mm²/s and
    2.70e-5 s at 7.4e4 mm²/s."""
    assert crank_nicolson_steps(1e-3, 0.32, 2e-3, 0.5) == (160, pytest.approx(6.25e-6))
    n, dt = crank_nicolson_steps(1e-3, 0.074, 2e-3, 0.5)
    assert n == 37 and dt == pytest.approx(2.70e-5, rel=2e-3)
    assert 0.074 * dt / 2e-3**2 <= 0.5


@pytest.mark.parametrize("t_end", [1e-3, 1e-2, 1e-1, 1.0])
def test_cn_converges_to_analytic_second_order_in_space(t_end):
    """Fixed Δt = t/1000 on three grids isolates the spatial error; it falls by ~4 per
    halving of Δx. The error of the cell-centred scheme scales like Δx²/(D t) at early
    times (measured: 0.032 Δx²/(D t) p_in at t ≤ 0.1 s); at 1 s the profile is nearly the
    linear one, which the scheme holds exactly, so the error is far below that."""
    errors = []
    for dx in (4e-3, 2e-3, 1e-3):
        cell = _strip(dx)
        dt = t_end / 1000
        alpha = D_PAPER * dt / dx**2 * (1 + 1e-9)
        # α reaches 3000 at t = 1 s: backward-Euler start-up steps stop the ringing
        pressure = crank_nicolson_reference(
            cell, 1.0, D_PAPER, _no_mask(cell), t_end, alpha=alpha, rannacher_steps=2
        )[-1]
        errors.append(_profile_error(cell, pressure, t_end))
        assert errors[-1] <= 0.05 * dx**2 / (D_PAPER * t_end)
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    assert all(3.0 <= r <= 5.0 for r in ratios), (errors, ratios)


def test_cn_paper_setting_first_frame():
    """The paper's plain scheme (α = 1/2, 160 steps, one 1 ms frame, Δx = 2 mm)."""
    cell = _strip(2e-3, length=0.2)
    pressure = crank_nicolson_reference(cell, 1e5, D_PAPER, _no_mask(cell), 1e-3)[-1]
    error = _profile_error(cell, pressure, 1e-3, p_in=1e5)
    # spatial part alone is 4.05e-4 p_in (previous test); time stepping adds little
    assert 3e-4 <= error <= 6e-4
    assert pressure.min() >= 0 and pressure.max() <= 1e5


def test_cn_oblong_cells_use_smaller_spacing():
    """Δx ≠ Δy: α refers to the smaller spacing, and the 1-D answer is unchanged."""
    cell = HeleShawCell(length=0.2, width=0.004, spacing=(2e-3, 1e-3))
    assert crank_nicolson_steps(1e-3, D_PAPER, 1e-3, 0.5)[0] == 640
    pressure = crank_nicolson_reference(cell, 1.0, D_PAPER, _no_mask(cell), 1e-3)[-1]
    error = _profile_error(cell, pressure, 1e-3)
    assert 3e-4 <= error <= 6e-4  # the x error of Δx = 2 mm, as on square cells
    assert np.ptp(pressure, axis=1).max() <= 1e-12  # nothing varies across the flow


def test_frames_chain_and_per_frame_diffusivity():
    """Pressure carries over between frames, and since ∂P/∂t = D(t) ∇²P the 1-D result
    after frames with D1 then D2 is the analytic one at the time (D1 t1 + D2 t2)/D1."""
    cell = _strip(2e-3, length=0.3)
    masks = _no_mask(cell, 4)
    frames = crank_nicolson_reference(cell, 1.0, D_PAPER, masks, 0.5e-3)
    whole = crank_nicolson_reference(cell, 1.0, D_PAPER, masks[:1], 2e-3)
    np.testing.assert_allclose(frames[-1], whole[0], rtol=0, atol=1e-13)

    d_seq = [0.32, 0.32, 0.08, 0.08]
    frames = crank_nicolson_reference(cell, 1.0, d_seq, masks, 1e-3)
    t_eff = (2 * 0.32 + 2 * 0.08) * 1e-3 / 0.32
    error = _profile_error(cell, frames[-1], t_eff)
    assert error <= 0.05 * 2e-3**2 / (0.32 * t_eff)
    # and it differs clearly from the run with constant D (the D sequence is used)
    const = crank_nicolson_reference(cell, 1.0, 0.32, masks, 1e-3)
    assert np.abs(const[-1] - frames[-1]).max() > 10 * error


@pytest.mark.parametrize("spacing", [2e-3, (4e-3, 2e-3)], ids=["square", "dx!=dy"])
def test_steady_initial_field_stays_put_and_long_run_reaches_laplace(spacing):
    cell = HeleShawCell(length=0.04, width=0.02, spacing=spacing)
    mask = np.zeros(cell.shape, dtype=bool)
    mask[:6, 4:6] = True
    steady = steady_pressure(cell, 1.0, mask).data
    out = crank_nicolson_reference(cell, 1.0, D_PAPER, mask[None], 1e-3, initial=steady)
    np.testing.assert_allclose(out[0], steady, rtol=0, atol=1e-13)
    # from zero: τ = L²/D = 5 ms, so 40 frames of 1 ms (exp(-π² 8) ≈ 1e-34) reach it
    out = crank_nicolson_reference(cell, 1.0, D_PAPER, np.repeat(mask[None], 40, 0), 1e-3)
    np.testing.assert_allclose(out[-1], steady, rtol=0, atol=1e-12)
    assert np.all(out[:, mask] == 1.0)


def _growing_channel_masks(cell, n_frames):
    nx, ny = cell.shape
    masks = np.zeros((n_frames,) + cell.shape, dtype=bool)
    masks[n_frames // 3 :, : nx // 3, ny // 2 - 2 : ny // 2 + 2] = True
    masks[2 * n_frames // 3 :, : 2 * nx // 3, ny // 2 - 2 : ny // 2 + 2] = True
    return masks


def _step_history(alpha, rannacher_steps):
    """Every step as a frame, with the channel growing twice (the paper's sequence)."""
    cell = HeleShawCell(length=0.06, width=0.04, spacing=2e-3)
    masks = _growing_channel_masks(cell, 60)
    _, dt = crank_nicolson_steps(1e-3, D_PAPER, 2e-3, alpha)
    history = crank_nicolson_reference(
        cell, 1.0, D_PAPER, masks, dt, alpha=alpha, rannacher_steps=rannacher_steps
    )
    rise = np.diff(np.concatenate([np.zeros((1,) + cell.shape), history]), axis=0)
    return history, rise


def test_cn_bounded_and_monotone_at_paper_alpha():
    """At α = 1/2 the paper's sequence stays in [0, p_in] and never decreases."""
    history, rise = _step_history(0.5, 0)
    assert history.min() >= 0.0
    assert history.max() <= 1.0
    assert rise.min() >= -1e-14


def test_cn_rings_at_large_alpha_and_rannacher_removes_it():
    history, rise = _step_history(5.0, 0)
    assert history.max() > 1.2  # the known Crank–Nicolson overshoot (measured 1.40)
    assert rise.min() < -0.5
    history, rise = _step_history(5.0, 1)
    assert history.min() >= 0.0 and history.max() <= 1.0
    assert rise.min() > -0.01


def test_iterator_matches_array_and_progress():
    cell = HeleShawCell(length=0.02, width=0.01, spacing=2e-3)
    masks = _growing_channel_masks(cell, 3)
    array = crank_nicolson_reference(cell, 2.0, 0.1, masks, 1e-3, progress=True)
    frames = list(iter_crank_nicolson(cell, 2.0, 0.1, masks, 1e-3))
    np.testing.assert_array_equal(np.stack(frames), array)


def test_cn_bad_input():
    cell = HeleShawCell(length=0.02, width=0.01, spacing=2e-3)
    masks = _no_mask(cell, 2)
    ok = dict(cell=cell, p_in=1.0, diffusivity=0.3, masks=masks, frame_interval=1e-3)

    def call(**changes):
        return crank_nicolson_reference(**{**ok, **changes})

    with pytest.raises(TypeError, match="masks.*boolean"):
        call(masks=masks.astype(np.uint8))
    with pytest.raises(ValueError, match="masks.*shape"):
        call(masks=np.zeros((2, 3, 4), dtype=bool))
    with pytest.raises(ValueError, match="diffusivity"):
        call(diffusivity=-0.3)
    with pytest.raises(ValueError, match="diffusivity"):
        call(diffusivity=np.nan)
    with pytest.raises(ValueError, match="diffusivity.*frame 1"):
        call(diffusivity=[0.3, np.nan])
    with pytest.raises(ValueError, match="one value per frame"):
        call(diffusivity=[0.3, 0.3, 0.3])
    with pytest.raises(ValueError, match="p_in"):
        call(p_in=0.0)
    with pytest.raises(ValueError, match="p_in"):
        call(p_in=-1e3)
    for bad in (0.0, -1e-3, np.inf, np.nan):
        with pytest.raises(ValueError, match="frame_interval"):
            call(frame_interval=bad)
    with pytest.raises(ValueError, match="initial"):
        call(initial=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="rannacher_steps"):
        call(rannacher_steps=-1)
    with pytest.raises(ValueError, match="alpha"):
        call(alpha=0.0)


# -- steady Laplace --------------------------------------------------------------------


@pytest.mark.parametrize("method", ["direct", "amg"])
@pytest.mark.parametrize("spacing", [2e-3, (4e-3, 2e-3)], ids=["square", "dx!=dy"])
def test_steady_linear_profile(method, spacing):
    cell = HeleShawCell(length=0.2, width=0.08, spacing=spacing)
    p_in = 1e5
    field = steady_pressure(cell, p_in, method=method)
    exact = p_in * (1 - cell.x / cell.length)
    assert np.abs(field.data - exact[:, None]).max() <= 1e-10 * p_in
    assert field.grid is cell.grid


@pytest.mark.parametrize("method", ["direct", "amg"])
def test_steady_with_mask_bounded_and_discrete_laplace(method):
    cell = HeleShawCell(length=0.2, width=0.08, spacing=(4e-3, 2e-3))
    mask = _growing_channel_masks(cell, 3)[-1]
    p_in = 1e5
    field = steady_pressure(cell, p_in, mask, method=method)
    data = field.data
    assert np.all(data[mask] == p_in)
    assert data.min() >= 0.0 and data.max() <= p_in
    a_mat, b_vec = laplacian_system(cell, mask, 1.0, p_in)
    residual = a_mat @ data.ravel() + b_vec
    assert np.abs(residual).max() <= 1e-11 * np.abs(b_vec).max()
    # the channel raises the pressure everywhere above the no-channel profile
    assert np.all(data >= steady_pressure(cell, p_in).data - 1e-9 * p_in)


def test_steady_layered_medium():
    """With D(x) the steady flux is uniform: pressure drops follow the harmonic rule."""
    cell = HeleShawCell(length=0.1, width=0.02, spacing=2e-3)
    nx, ny = cell.shape
    d_x = np.where(np.arange(nx) < nx // 2, 1.0, 0.25)
    field = steady_pressure(cell, 1.0, diffusivity=np.repeat(d_x[:, None], ny, 1)).data
    # continuous answer for two layers of equal thickness: resistances 1 and 4
    x = cell.x
    half = cell.length / 2
    q = 1.0 / (half / 1.0 + half / 0.25)
    exact = np.where(x < half, 1 - q * x, 1 - q * half - q * (x - half) / 0.25)
    assert np.abs(field[:, 0] - exact).max() <= 1e-12


def test_steady_bad_input():
    cell = HeleShawCell(length=0.02, width=0.01, spacing=2e-3)
    with pytest.raises(ValueError, match="method"):
        steady_pressure(cell, 1.0, method="gauss")
    with pytest.raises(ValueError, match="p_in"):
        steady_pressure(cell, -1.0)
    with pytest.raises(TypeError, match="channel_mask"):
        steady_pressure(cell, 1.0, np.zeros(cell.shape))
    isolated = np.ones(cell.shape)
    isolated[3:6] = 0.0  # a wall of zero permeability cuts the outlet side off
    isolated[8:] = 0.0
    for method in ("direct", "amg"):
        with pytest.raises(ValueError, match="35 cell.*isolated"):
            steady_pressure(cell, 1.0, diffusivity=isolated, method=method)


# -- Jacobi relaxation (the paper's eq:relax / eq:convergence) -------------------------


def _jacobi_prediction(nx: int, tolerance: float) -> tuple[float, float]:
    """Sweeps and final max error of Jacobi from P = 0, from its slowest mode alone.

    The slowest error mode is sin(π x / L) with factor ρ = 1 − (1 − cos(π/nx))/2 per
    sweep; the initial error −p_in (1 − x/L) has amplitude 2/π in it, its mean
    absolute update is (1 − ρ) a (2/π). The rule stops when that is < p_in·tolerance.
    """
    gap = (1 - math.cos(math.pi / nx)) / 2
    sweeps = math.log(tolerance * math.pi**2 / (4 * gap)) / math.log(1 - gap)
    error = tolerance * math.pi / (2 * gap)
    return sweeps, error


def test_jacobi_reproduces_paper_stopping_rule():
    cell = HeleShawCell(length=0.12, width=0.04, spacing=2e-3)  # 60 x 20
    p_in = 2e5
    tolerance = 1e-8
    field, info = jacobi_relaxation(cell, p_in, tolerance=tolerance)
    assert info["converged"]
    assert info["mean_update"] < p_in * tolerance
    # one sweep fewer does not satisfy eq:convergence
    with pytest.warns(RuntimeWarning, match="max_sweeps"):
        _, before = jacobi_relaxation(cell, p_in, tolerance=tolerance,
                                      max_sweeps=info["sweeps"] - 1)
    assert not before["converged"]
    assert before["mean_update"] >= p_in * tolerance

    exact = steady_pressure(cell, p_in).data
    error = np.abs(field.data - exact).max() / p_in
    sweeps_pred, error_pred = _jacobi_prediction(cell.shape[0], tolerance)
    # recorded: 60 x 20 stops after 14 929 sweeps (predicted 14 927), 2.29e-5 p_in
    # from the exact answer (predicted 2.29e-5): 2300 times the threshold
    assert info["sweeps"] == pytest.approx(sweeps_pred, rel=2e-3)
    assert error == pytest.approx(error_pred, rel=0.01)
    assert error > 100 * tolerance


def test_jacobi_converges_to_steady_with_mask_and_oblong_cells():
    cell = HeleShawCell(length=0.06, width=0.04, spacing=(6e-3, 2e-3))  # 10 x 20
    mask = np.zeros(cell.shape, dtype=bool)
    mask[:4, 8:12] = True
    field, info = jacobi_relaxation(cell, 1.0, mask, tolerance=1e-14)
    assert info["converged"]
    # the paper's relaxation holds p_in at the channel cells' centres (θ = 1)
    exact = steady_pressure(cell, 1.0, mask, edge_fractions=1.0).data
    assert np.abs(field.data - exact).max() <= 1e-10
    # which the default steady field does not: there p_in is on the channel's faces
    assert np.abs(field.data - steady_pressure(cell, 1.0, mask).data).max() > 1e-2
    assert np.all(field.data[mask] == 1.0)


def test_jacobi_initial_and_bad_input():
    cell = HeleShawCell(length=0.02, width=0.01, spacing=2e-3)
    exact = steady_pressure(cell, 1.0).data
    _, info = jacobi_relaxation(cell, 1.0, initial=exact)
    assert info["sweeps"] == 1 and info["mean_update"] < 1e-15
    with pytest.raises(ValueError, match="initial"):
        jacobi_relaxation(cell, 1.0, initial=np.zeros((2, 2)))
    with pytest.raises(ValueError, match="max_sweeps"):
        jacobi_relaxation(cell, 1.0, max_sweeps=0)
    with pytest.raises(ValueError, match="tolerance"):
        jacobi_relaxation(cell, 1.0, tolerance=-1.0)
    with pytest.raises(ValueError, match="p_in"):
        jacobi_relaxation(cell, 0.0)


@pytest.mark.slow
def test_jacobi_paper_grid():
    """350 x 160, tolerance 1e-8 (SPEC: about 3.3e5 sweeps, 8e-4 p_in from exact).
    Measured: 332 877 sweeps (predicted 332 875), 7.80e-4 p_in (predicted 7.80e-4)."""
    cell = HeleShawCell()
    p_in = 1e5
    field, info = jacobi_relaxation(cell, p_in)
    error = np.abs(field.data - steady_pressure(cell, p_in).data).max() / p_in
    sweeps_pred, error_pred = _jacobi_prediction(350, 1e-8)
    assert info["sweeps"] == pytest.approx(3.3e5, rel=0.03)
    assert info["sweeps"] == pytest.approx(sweeps_pred, rel=2e-3)
    assert error == pytest.approx(8e-4, rel=0.05)
    assert error == pytest.approx(error_pred, rel=0.01)
