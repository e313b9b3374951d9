"""The exponential solver against independent references.

References: the Chebyshev identity evaluated with numpy's Chebyshev module,
``scipy.sparse.linalg.expm_multiply`` on the operator of
:func:`pde_granular.operators.laplacian_system` (a separate implementation of the
stencil), the semi-discrete 1-D eigen-solution, and eq:analytic.
"""

from __future__ import annotations

import numpy as np
import pytest
from numpy.polynomial import chebyshev as npcheb
from pde.solvers.base import SolverBase
from pde.trackers.base import TrackerBase

from pde_granular import HeleShawCell, analytic_pressure_1d
from pde_granular.pdes import PorePressurePDE
from pde_granular.references.exact import exact_frames
from pde_granular.solvers import (
    ExponentialSolver,
    accumulation_bounds,
    chebyshev_coefficients,
    degree_for_tolerance,
    truncation_tails,
)
from trackers import ChannelMaskTracker

P_IN = 1e5
FRAME = 1e-3


class FrameRecorder(TrackerBase):
    """Copies the state at the end of every frame (before the next mask is set)."""

    def __init__(self, interval=FRAME):
        super().__init__(interrupts=interval)
        self.frames, self.times = [], []

    def handle(self, field, t):
        if t > 0:
            self.frames.append(field.data.copy())
            self.times.append(t)


def small_cell():
    return HeleShawCell(length=0.06, width=0.03, spacing=2e-3)  # 30 x 15


def finger_masks(shape, n):
    """A finger that grows, a side branch that appears and a frame where it vanishes."""
    nx, ny = shape
    masks = np.zeros((n,) + shape, dtype=bool)
    for k in range(n):
        masks[k, : 2 + 2 * k, ny // 2 - 1 : ny // 2 + 1] = True
        if k % 3 == 1:
            masks[k, 3:6, 2:4] = True
    masks[n - 2] = False  # the channel closes for one frame
    return masks


def run(eq, masks, **solver_args):
    rec = FrameRecorder()
    masker = ChannelMaskTracker(masks, FRAME, pde=eq)
    state = eq.initial_state()
    _, info = eq.solve(state, t_range=len(masks) * FRAME, solver="exponential",
                       tracker=[rec, masker], ret_info=True, **solver_args)
    return np.array(rec.frames), rec.times, info["solver"]


# Chebyshev coefficients ------------------------------------------------------------
@pytest.mark.parametrize("lam", [0.0, 0.3, 7.0, 640.0])
def test_chebyshev_series_reproduces_exponential(lam):
    c = chebyshev_coefficients(lam)
    x = np.linspace(-1, 1, 41)
    assert c.sum() == pytest.approx(1.0, abs=1e-14)  # T_k(1) = 1, exp(0) = 1
    np.testing.assert_allclose(npcheb.chebval(x, c), np.exp(lam * (x - 1) / 2), atol=1e-13)


@pytest.mark.parametrize("lam", [5.0, 640.0, 6400.0])
def test_truncated_series_error_is_bounded_by_its_tail(lam):
    """The stability polynomial of degree m stays within tail(m) of exp on [−1, 1]."""
    c = chebyshev_coefficients(lam)
    tails = truncation_tails(c)
    x = np.cos(np.linspace(0, np.pi, 2001))
    exact = np.exp(lam * (x - 1) / 2)
    for tol in (1e-2, 1e-4, 1e-8):
        m = degree_for_tolerance(c, tol)
        p = npcheb.chebval(x, c[: m + 1])
        assert tails[m] <= tol
        assert np.abs(p - exact).max() <= tails[m] * (1 + 1e-9) + 1e-13  # + round-off of ~m ulp
        assert p.min() >= -tails[m] - 1e-15 and p.max() <= 1 + 1e-15  # no amplification


@pytest.mark.parametrize("lam", [3.0, 640.0])
def test_accumulated_error_bound_over_many_intervals(lam):
    """Repeating a truncated step N times: its error against exp(Nλ(x−1)/2) stays in A[m]."""
    c = chebyshev_coefficients(lam)
    bounds = accumulation_bounds(c, lam)
    x = 1 - np.geomspace(1e-7, 2, 4000)  # dense near x = 1, the slow modes
    for tol in (1e-3, 1e-6):
        m = int(np.nonzero(bounds <= tol)[0][0])
        step = npcheb.chebval(x, c[: m + 1]) + (1 - c[: m + 1].sum())  # weight on P
        exact = np.exp(lam * (x - 1) / 2)
        worst = 0.0
        power, power_exact = np.ones_like(x), np.ones_like(x)
        for _ in range(3000):
            power, power_exact = power * step, power_exact * exact
            worst = max(worst, np.abs(power - power_exact).max())
        assert worst <= bounds[m]
        assert worst > 1e-3 * bounds[m]  # and the bound is not vacuous


def test_degree_grows_like_sqrt_of_stiffness():
    tails = truncation_tails(chebyshev_coefficients(640.0))
    assert np.all(np.diff(tails) <= 0) and tails[-1] == 0
    m4 = degree_for_tolerance(chebyshev_coefficients(640.0), 1e-4)
    m8 = degree_for_tolerance(chebyshev_coefficients(640.0), 1e-8)
    m4_big = degree_for_tolerance(chebyshev_coefficients(4 * 640.0), 1e-4)
    assert 40 < m4 < m8 < 160
    assert m4_big == pytest.approx(2 * m4, rel=0.15)  # m ∝ √λ


# the solver --------------------------------------------------------------------------
def test_registered_with_pypde():
    assert SolverBase._subclasses["exponential"] is ExponentialSolver


@pytest.mark.parametrize("tolerance", [1e-4, 1e-8])
def test_changing_masks_match_expm_reference(tolerance):
    cell = small_cell()
    masks = finger_masks(cell.shape, 8)
    eq = PorePressurePDE(cell, P_IN, 0.32)
    frames, times, info = run(eq, masks, tolerance=tolerance)
    ref = exact_frames(cell, P_IN, 0.32, masks, FRAME)
    np.testing.assert_allclose(times, FRAME * np.arange(1, 9), rtol=0, atol=1e-15)
    err = np.abs(frames - ref).max() / P_IN
    assert err <= tolerance
    assert err > 1e-3 * tolerance  # the degree follows the tolerance, not far tighter
    assert info["estimated_error"] <= info["estimated_error_accumulated"] <= 0.5 * tolerance
    assert info["estimated_error_sum"] >= info["estimated_error"]
    assert info["steps"] == 8 and info["kernel"] == "uniform-diffusion"
    assert frames.min() >= 0 and frames.max() <= P_IN


def test_rigid_medium_semidiscrete_and_analytic():
    cell = HeleShawCell(length=0.2, width=4e-3, spacing=2e-3)  # 100 x 2
    nx = cell.shape[0]
    d, dx = 0.32, 2e-3
    eq = PorePressurePDE(cell, P_IN, d)
    frames, _, _ = run(eq, np.zeros((5,) + cell.shape, bool), tolerance=1e-10)
    # exact semi-discrete solution from the eigenbasis of the 1-D operator
    main = np.full(nx, -2.0)
    main[[0, -1]] = -3.0
    T = (np.diag(main) + np.diag(np.ones(nx - 1), 1) + np.diag(np.ones(nx - 1), -1)) * d / dx**2
    b = np.zeros(nx)
    b[0] = 2 * P_IN * d / dx**2
    steady = np.linalg.solve(T, -b)
    lam, vec = np.linalg.eigh(T)
    exact = steady + vec @ (np.exp(lam * 5 * FRAME) * (vec.T @ -steady))
    np.testing.assert_allclose(frames[-1], np.repeat(exact[:, None], 2, 1), atol=1e-9 * P_IN)
    # and the continuum solution within the grid's spatial error
    analytic = analytic_pressure_1d(cell.x, 5 * FRAME, cell.length, d, P_IN)
    assert np.abs(frames[-1].mean(axis=1) - analytic).max() < 2e-3 * P_IN


def test_uniformization_and_threads_agree_with_chebyshev():
    cell = small_cell()
    masks = finger_masks(cell.shape, 4)
    ref, _, _ = run(PorePressurePDE(cell, P_IN, 0.32), masks, tolerance=1e-10)
    uni, _, info = run(PorePressurePDE(cell, P_IN, 0.32), masks, tolerance=1e-8,
                       method="uniformization")
    par, _, _ = run(PorePressurePDE(cell, P_IN, 0.32), masks, tolerance=1e-10, parallel=True)
    assert info["uniformization_intervals"] == 4
    assert np.abs(uni - ref).max() < 1e-8 * P_IN
    assert np.abs(par - ref).max() < 1e-12 * P_IN


def test_diffusivity_field_uses_pde_kernel():
    cell = small_cell()
    rng = np.random.default_rng(3)
    field = rng.uniform(0.05, 0.5, cell.shape)
    masks = finger_masks(cell.shape, 3)
    frames, _, info = run(PorePressurePDE(cell, P_IN, field), masks, tolerance=1e-8)
    assert info["kernel"] == "pde-rate-kernel"
    ref = exact_frames(cell, P_IN, field, masks, FRAME)
    assert np.abs(frames - ref).max() < 1e-8 * P_IN


def test_diffusivity_change_between_frames():
    """D set by a tracker between stepper calls is honoured (no stale stiffness)."""
    cell = small_cell()
    eq = PorePressurePDE(cell, P_IN, 0.32)
    masks = finger_masks(cell.shape, 4)

    class Switch(TrackerBase):
        def handle(self, field, t):
            eq.set_diffusivity(0.32 if round(t / FRAME) % 2 == 0 else 0.05)

    rec = FrameRecorder()
    eq.solve(eq.initial_state(), t_range=4 * FRAME, solver="exponential", tolerance=1e-9,
             tracker=[rec, ChannelMaskTracker(masks, FRAME, pde=eq), Switch(interrupts=FRAME)])
    P = np.zeros(cell.shape)
    for k, mask in enumerate(masks):
        d = 0.32 if k % 2 == 0 else 0.05
        P = exact_frames(cell, P_IN, d, mask[None], FRAME, initial=P)[-1]
    assert np.abs(rec.frames[-1] - P).max() < 1e-9 * P_IN


def test_strong_advection_falls_back_to_uniformization():
    cell = small_cell()
    v = np.zeros((2,) + cell.shape)
    v[0] = 50.0  # m/s: cell Péclet 50 * 2e-3 / 1e-3 = 100
    eq = PorePressurePDE(cell, P_IN, 1e-3, velocity=v, compaction=False)
    frames, _, info = run(eq, np.zeros((2,) + cell.shape, bool), tolerance=1e-6)
    assert info["uniformization_intervals"] >= 1
    assert np.isfinite(frames).all() and frames.min() >= 0 and frames.max() <= P_IN
    eq2 = PorePressurePDE(cell, P_IN, 1e-3, velocity=v, compaction=False)
    with pytest.raises(FloatingPointError, match="spectrum"):
        run(eq2, np.zeros((2,) + cell.shape, bool), tolerance=1e-6, method="chebyshev")


def test_long_interval_without_trackers_reaches_steady_state():
    cell = small_cell()
    eq = PorePressurePDE(cell, P_IN, 0.32)
    res = eq.solve(eq.initial_state(), t_range=0.5, solver="exponential", tolerance=1e-8)
    np.testing.assert_allclose(res.data, P_IN * (1 - cell.x / cell.length)[:, None] + 0 * res.data,
                               atol=1e-8 * P_IN)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(tolerance=-1.0), "`tolerance`"),
        (dict(tolerance=2.0), "`tolerance`"),
        (dict(method="rk4"), "`method`"),
        (dict(max_step=0.0), "`max_step`"),
        (dict(precision="half"), "`precision`"),
    ],
)
def test_bad_arguments_are_named(kwargs, match):
    eq = PorePressurePDE(small_cell(), P_IN, 0.32)
    with pytest.raises(ValueError, match=match):
        ExponentialSolver(eq, **kwargs)


def test_non_finite_state_is_refused():
    eq = PorePressurePDE(small_cell(), P_IN, 0.32)
    state = eq.initial_state()
    state.data[3, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        eq.solve(state, t_range=1e-3, solver="exponential", tracker=None)


def test_nonlinear_and_foreign_pdes_are_refused():
    cell = small_cell()
    with pytest.raises(ValueError, match="affine"):
        ExponentialSolver(PorePressurePDE(cell, P_IN, 0.32, nonlinear=True))
    import pde

    with pytest.raises(TypeError, match="PorePressurePDE"):
        ExponentialSolver(pde.DiffusionPDE())


def _numpy_laplacian(w, left, right, idx2, idy2):
    """∇²w of the sweeps' stencil in numpy: x ghosts 2·face − w (``left`` at x = 0,
    ``right`` at x = L), sealed y walls."""
    padded = np.pad(w, 1, mode="edge")
    padded[0, 1:-1] = 2 * left - w[0]
    padded[-1, 1:-1] = 2 * right - w[-1]
    return ((padded[:-2, 1:-1] + padded[2:, 1:-1] - 2 * w) * idx2
            + (padded[1:-1, :-2] + padded[1:-1, 2:] - 2 * w) * idy2)


def test_sparse_clenshaw_step_matches_the_masked_stencil():
    """The sweep with the mask and edges applied afterwards equals the masked loop.

    Reference: an explicit numpy evaluation of ``a·v + α(u + sd·(∇²u + extra·(p_in − u)))
    − out`` off the mask and ``a·v + α u − out`` on it, with the x ghosts 2·face − u and
    sealed y walls.
    """
    from pde_granular.solvers import _sweeps

    rng = np.random.default_rng(3)
    nx, ny = 23, 17
    v, u, out = (rng.uniform(0.0, P_IN, (nx, ny)) for _ in range(3))
    mask = np.zeros((nx, ny), dtype=bool)
    mask[:8, 7:9] = True
    mask[4, 2:14] = True
    extra = np.zeros((nx, ny))
    extra[8, 7:9] = 3e5
    extra[:8, 6] = 1e5
    extra[mask] = 7.0  # never read inside the mask
    a, alpha, sd, p_in, p_out, idx2, idy2 = 0.3, 2.0, 1e-6, 3e4, 5e3, 2.5e5, 1.6e5
    lap = _numpy_laplacian(u, p_in, p_out, idx2, idy2)
    expected = np.where(mask, a * v + alpha * u - out,
                        a * v + alpha * (u + sd * (lap + extra * (p_in - u))) - out)
    masked, edges, edge_extra = _sweeps._sparse_cells(mask, extra)
    assert masked.size == mask.sum() and edges.size == np.count_nonzero(extra[~mask])
    for parallel in (False, True):
        got = out.copy()
        _sweeps.clenshaw_sparse(v, u, got, masked, edges, edge_extra, np.empty(masked.size),
                                a, alpha, sd, p_in, p_out, idx2, idy2, parallel)
        np.testing.assert_allclose(got, expected, rtol=1e-13, atol=1e-9)
    old = out.copy()
    _sweeps.clenshaw_serial(v, u, old, mask, extra, a, alpha, sd, p_in, p_out, idx2, idy2)
    np.testing.assert_allclose(old, expected, rtol=1e-13, atol=1e-9)


def test_chebyshev_row_blocks_match_the_forward_recurrence():
    """The row-block path (halo exchange every ``depth`` steps) gives the serial values.

    Reference: ``Σ c_k T_k(X) P + (1 − Σ c_k) P`` by the forward three-term recurrence
    in numpy on the augmented vector (w, β), X from an explicit stencil (x ghosts
    2·β·face − w, sealed y walls, the edge term, the identity in the mask). Several
    block counts, depths and chunk sizes, some blocks only ``depth`` rows high; all of
    them equal the serial Clenshaw sum bit for bit.
    """
    from pde_granular.solvers import _sweeps

    rng = np.random.default_rng(5)
    nx, ny = 41, 13
    mask = np.zeros((nx, ny), dtype=bool)
    mask[:15, 5:7] = True
    mask[20, 1:12] = True
    extra = np.zeros((nx, ny))
    extra[15, 5:7] = 2e5
    extra[:15, 4] = 1e5
    extra[mask] = 0.0
    p_in, p_out, sd, idx2, idy2 = 3e4, 5e3, 1e-6, 2.5e5, 1.6e5
    P = rng.uniform(0.0, p_in, (nx, ny))
    P[mask] = p_in
    m = 23
    coeffs = rng.uniform(-1.0, 1.0, m + 1) / (1.0 + np.arange(m + 1)) ** 2

    def X(w, beta):
        lap = _numpy_laplacian(w, beta * p_in, beta * p_out, idx2, idy2)
        return np.where(mask, w, w + sd * (lap + extra * (beta * p_in - w)))

    t_prev, t_cur = P.copy(), X(P, 1.0)  # β stays 1: X maps the constant to itself
    expected = coeffs[0] * t_prev + coeffs[1] * t_cur
    for k in range(2, m + 1):
        t_prev, t_cur = t_cur, 2 * X(t_cur, 1.0) - t_prev
        expected += coeffs[k] * t_cur
    expected += (1.0 - coeffs.sum()) * P

    masked, edges, edge_extra = _sweeps._sparse_cells(mask, extra)
    results = {}
    for threads, depth, chunk in ((1, 8, 16), (2, 8, 16), (2, 3, 1), (3, 5, 2), (4, 10, 4),
                                  (5, 8, 100)):
        got = P.copy()
        wa, wb, acc = (np.full((nx, ny), np.nan) for _ in range(3))
        _sweeps.chebyshev_diffusion(got, wa, wb, acc, masked, edges, edge_extra,
                                    np.empty(masked.size), sd, coeffs, m, p_in, p_out, idx2,
                                    idy2, -1e12, 1e12, threads, depth, chunk)
        results[threads, depth, chunk] = got
        np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-7)
    serial = results[1, 8, 16]
    for key, got in results.items():
        assert np.array_equal(got, serial), key
    # the float32 recurrence: the same reference to its round-off, the same
    # configurations; its rows and blocks run the serial arithmetic too
    singles = {}
    for threads, depth, chunk in ((1, 8, 16), (2, 8, 16), (2, 3, 1), (3, 5, 2)):
        got = P.copy()
        V, wa, wb = (np.full((nx, ny), np.nan, dtype=np.float32) for _ in range(3))
        _sweeps.chebyshev_diffusion_single(
            got, V, wa, wb, masked, edges, edge_extra.astype(np.float32),
            np.empty(masked.size, dtype=np.float32), sd, coeffs, m, p_in, p_out, idx2, idy2,
            -1e12, 1e12, threads, depth, chunk)
        singles[threads, depth, chunk] = got
        assert got.dtype == np.float64
        gap = np.abs(got - expected).max() / p_in
        # float32 holds ~6e-8 relative; m = 23 steps of |b_k| ≲ Σ|c_k| · p_in
        assert 1e-9 < gap < 2e-5, (threads, depth, chunk, gap)
    for key, got in singles.items():
        assert np.array_equal(got, singles[1, 8, 16]), key


def test_single_precision_sweeps_match_expm_reference():
    """``precision="single"`` (float32 recurrence) against ``expm_multiply``.

    The round-off it adds is of the order of float32's resolution times the size of
    the Clenshaw iterates, far below the tolerances it is chosen for (1e-3 and up):
    the frames stay within the tolerance of the exact ones, and within 1e-5 p_in of
    the double-precision frames of the same tolerance.
    """
    cell = small_cell()
    masks = finger_masks(cell.shape, 8)
    ref = exact_frames(cell, P_IN, 0.32, masks, FRAME)
    single, _, info = run(PorePressurePDE(cell, P_IN, 0.32), masks, tolerance=1e-3,
                          precision="single")
    double, _, info_d = run(PorePressurePDE(cell, P_IN, 0.32), masks, tolerance=1e-3,
                            precision="double")
    assert info["precision"] == "single" and info_d["precision"] == "double"
    assert info["rate_evaluations"] == info_d["rate_evaluations"]  # the same degrees
    assert np.abs(single - ref).max() / P_IN <= 1e-3
    gap = np.abs(single - double).max() / P_IN
    assert 1e-9 < gap < 1e-5  # float32 ran, and its round-off is small
    # 2 threads (row blocks) give the serial float32 values
    par, _, _ = run(PorePressurePDE(cell, P_IN, 0.32), masks, tolerance=1e-3,
                    precision="single", parallel=True)
    assert np.array_equal(par, single)


@pytest.mark.parametrize("tolerance, expected", [(1e-2, "single"), (1e-3, "single"),
                                                 (1e-4, "double"), (1e-8, "double")])
def test_precision_auto_follows_the_tolerance(tolerance, expected):
    cell = small_cell()
    _, _, info = run(PorePressurePDE(cell, P_IN, 0.32), finger_masks(cell.shape, 2),
                     tolerance=tolerance)
    assert info["precision"] == expected
