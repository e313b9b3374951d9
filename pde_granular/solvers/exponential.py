"""Exponential time integration of the pore pressure, registered with py-pde.

Between two tracker interrupts (one camera frame, 1 ms) the channel mask, the
diffusivity and the velocity are fixed, so eq:airevolution is the linear, autonomous
system ``dP/dt = A P + b`` of its semi-discretisation. Its exact solution over the
interval τ is ``exp(τA)`` applied to the augmented state ``(P, 1)``; this solver
evaluates that propagator with a polynomial in the rate, to a tolerance the user sets.

* ``chebyshev``: Chebyshev expansion of the exponential on ``[−ρ, 0]`` with ``ρ`` the
  PDE's Gershgorin bound (see :mod:`pde_granular.solvers.chebyshev`). A degree
  ``m ≈ √(ρτ ln(1/ε))`` suffices; at D = 0.32 m²/s on the 2 mm grid (ρτ = 640 for a
  1 ms frame) that is 87 sweeps for a run tolerance of 1e-4 (the degree bounds the
  error accumulated over any number of frames) instead of the 320 explicit-Euler
  steps that stability alone requires. Exact for the step at t = 0 and at every mask change (the
  exponential of the semi-discrete system has no ringing to damp). Its error bound
  holds for a symmetric rate, i.e. pure diffusion.
* ``uniformization``: ``exp(τA) = Σ_k Poisson(k; ρτ/2) X^k`` with
  ``X = I + 2A/ρ`` entrywise non-negative. Every term is a convex combination, so the
  discrete maximum principle holds term by term and the error bound holds in the max
  norm for any upwinded advection; it costs about ρτ/2 sweeps (no faster than
  explicit Euler) and is the fallback for rates whose spectrum is not real.

With ``method="auto"`` the Chebyshev propagator is used and its iterates are checked
against the a-priori bound; an interval on which they grow (a non-real or positive
spectrum: strong advection, a compaction source) is redone by uniformisation.

The constant part ``b`` collects everything that does not multiply P: the Dirichlet
faces, the channel cells and, with a compaction term, the forcing ``−(P0/φ)∇·v`` of
the absolute-pressure source ``−((P + P0)/φ)∇·v``. It is carried by the augmented
component of ``(P, 1)`` (see :mod:`pde_granular.solvers._sweeps`), an eigenvector of
eigenvalue 0 that both polynomials reproduce exactly because their coefficients are
completed to sum to one; the forcing is therefore propagated exactly, like the
boundary values, and needs no splitting. Measured against ``expm_multiply`` of the
augmented system on a 50 x 10 grid with ``∇·v`` from −50 to +2000 1/s (1 ms and
50 ms from rest), the error stays below the tolerance (largest 4.2e-5 p_in at 1e-4,
1.5e-8 at 1e-6); ``tests/test_compaction_source.py`` checks the compacting and the
dilating case.

After each interval the pressure is projected onto the interval the exact solution
cannot leave, as the PDE reports it (:meth:`PorePressurePDE.invariant_bounds`):
``[min(p_out, P), max(p_in, P)]`` without a compaction term; with one, the absolute
pressure stays non-negative (``P ≥ −P0``) and the upper (lower) bound holds only where
no cell compacts (dilates). The exact solution lies in that set, so the projection
never increases the error; the size of the largest correction is reported in
``solver.info``.
"""

from __future__ import annotations

import math
from typing import Any

import numba as nb
import numpy as np
from pde.solvers.base import SolverBase
from scipy.stats import poisson

from ..validation import check_positive
from . import _sweeps, threads
from .chebyshev import accumulation_bounds, chebyshev_coefficients, truncation_tails

__all__ = ["ExponentialSolver"]

_METHODS = ("auto", "chebyshev", "uniformization")
_PRECISIONS = ("auto", "double", "single")
#: with ``precision="auto"``, tolerances from this one up run the uniform-diffusion
#: Chebyshev sweeps in float32 (their round-off, ~1e-5 p_in, is then ≤ 1 % of it)
SINGLE_FROM = 1e-3
# iterates larger than this multiple of the value range mean the spectral bound failed
_GROWTH_LIMIT = 4.0
# share of the tolerance given to the bound of the error accumulated over a run
# (see chebyshev.accumulation_bounds); the rest covers that the bound is a
# mode-by-mode (2-norm) statement applied in the max norm
_SAFETY = 0.5
# halo depth and row chunk of the threaded Clenshaw sweeps (_sweeps.chebyshev_diffusion's
# defaults), passed explicitly: a call that leaves a numba default out misses the
# dispatcher's fast path and re-resolves its types, ~0.1 ms per call
_DEPTH, _CHUNK = 8, 16


class ExponentialSolver(SolverBase):
    """Polynomial exponential integrator for :class:`~pde_granular.PorePressurePDE`.

    Use it by name, ``eq.solve(state, t_range, solver="exponential", tracker=[...])``,
    or pass an instance. Each call of the stepper advances the state over the whole
    interval between tracker interrupts in one propagator (to the tolerance); there is
    no time step to choose, so the ``dt`` that py-pde passes is not used for stepping
    (``max_step`` splits long intervals if wanted).

    Parameters
    ----------
    pde : PorePressurePDE
        The equation; its rate must be affine in P (``nonlinear=False``). The
        compaction source with the absolute pressure is affine (its ``P0`` part is a
        constant forcing) and is integrated exactly; the ideal-gas form is refused.
    tolerance : float
        Max-norm error allowed for the whole run, relative to ``p_in``. The degree of
        each propagator is chosen so that the error accumulated over any number of
        repeated intervals stays below half of it
        (:func:`~pde_granular.solvers.chebyshev.accumulation_bounds`); measured
        errors are in ``benchmarks/README.md``. ``solver.info`` records
        ``estimated_error`` (largest single-interval estimate),
        ``estimated_error_accumulated`` (largest accumulated bound) and
        ``estimated_error_sum`` (sum of the single-interval estimates: a strict but
        pessimistic bound, since without a compaction source the propagator of this
        equation is a max-norm contraction).
    method : {"auto", "chebyshev", "uniformization"}
        Propagator, see the module description.
    parallel : bool or None
        Spread the stencil sweeps over threads (rows of x). ``None`` (default) chooses
        the thread count every frame from the cores that are free
        (:func:`pde_granular.solvers.threads.choose_threads`): one thread while other
        processes keep the cores busy, where two threads were measured 11–25 times
        slower than one (``benchmarks/threads_under_load.py``, ``speed_ratios.py``);
        all free cores on an idle machine. ``True`` uses numba's
        current thread count (``numba.set_num_threads``), ``False`` one thread.
    precision : {"auto", "double", "single"}
        Arithmetic of the Chebyshev sweeps of uniform diffusion (the paper's model;
        the other rates and uniformisation always run in double). ``"single"`` keeps
        the state in float64 and runs the recurrence in float32: half the bytes per
        sweep, a sweep 1.4 times cheaper on the paper's grid (29.1 against 41.8 µs),
        at the price of a round-off of about 1e-5 p_in (measured on the case of
        ``benchmarks/speed_ratios.py``: 1.0e-5 against the double-precision frames
        over its 30 frames, 1.3e-5 over 400 frames, so it does not build up).
        ``"auto"`` (default) uses it for tolerances of at least :data:`SINGLE_FROM`,
        where that round-off is a hundredth of the tolerance or less, and double
        otherwise (there the round-off would be a tenth of the tolerance or more).
    max_step : float, optional
        Longest interval [s] one propagator covers; longer stepper calls are split.
        Default: split only where ρτ would exceed 1e6.
    backend : str
        Kept for py-pde's interface; the sweeps are always compiled with numba.
    """

    name = "exponential"

    def __init__(
        self,
        pde,
        *,
        tolerance: float = 1e-6,
        method: str = "auto",
        parallel: bool | None = None,
        max_step: float | None = None,
        backend: str = "numba",
        precision: str = "auto",
    ):
        super().__init__(pde, backend=backend)
        self.tolerance = check_positive("tolerance", tolerance)
        if self.tolerance >= 1:
            raise ValueError(f"`tolerance` is relative to p_in and must be < 1, got {tolerance}")
        if method not in _METHODS:
            raise ValueError(f"`method` must be one of {_METHODS}, got {method!r}")
        self.method = method
        if precision not in _PRECISIONS:
            raise ValueError(f"`precision` must be one of {_PRECISIONS}, got {precision!r}")
        self.precision = precision
        self.parallel = None if parallel is None else bool(parallel)
        self.max_step = None if max_step is None else check_positive("max_step", max_step)
        self.max_lambda = 1e6
        _check_pde(pde)

    # ------------------------------------------------------------------------------
    def make_stepper(self, state, dt: float | None = None):
        """Return ``stepper(state, t_start, t_end) -> t_end`` advancing ``state`` in place."""
        eq = self.pde
        _check_pde(eq)
        _check_state(eq, state)
        if dt is not None:
            check_positive("dt", dt)
        fast = (eq.terms == ("diffusion",) and eq.diffusivity_field is None
                and getattr(eq, "porosity_field", None) is None)
        if fast:
            single = (self.precision == "single"
                      or (self.precision == "auto" and self.tolerance >= SINGLE_FROM))
            propagator = _DiffusionPropagator(eq, single=single)
        else:
            propagator = _GenericPropagator(eq)
        self.info.update(
            dt=None,  # no step: the controller then keeps its tight interrupt tolerances
            dt_adaptive=True,
            steps=0,
            stochastic=False,
            tolerance=self.tolerance,
            method=self.method,
            kernel="uniform-diffusion" if fast else "pde-rate-kernel",
            precision="single" if fast and propagator.single else "double",
            parallel=self.parallel,
            threads_frames={},  # thread count -> stepper calls that used it
            threads_max=0,  # the most threads any interval ran on (storable)
            rate_evaluations=0,
            degree_max=0,
            estimated_error=0.0,
            estimated_error_sum=0.0,
            estimated_error_accumulated=0.0,
            clipped_max=0.0,
            uniformization_intervals=0,
            stiffness_max=0.0,
        )
        info = self.info
        target = _SAFETY * self.tolerance * eq.p_in  # allowed accumulated error [Pa]
        cache: dict[tuple[str, float], Any] = {}
        max_interval = self.max_step
        P = np.empty(eq.cell.shape)  # the state between the stepper's copies, reused

        def coefficients(kind: str, lam: float):
            key = (kind, lam)
            if key not in cache:
                if len(cache) > 64:
                    cache.clear()
                if kind == "chebyshev":
                    coeffs = chebyshev_coefficients(lam)
                    cache[key] = (coeffs, truncation_tails(coeffs),
                                  accumulation_bounds(coeffs, lam))
                else:
                    cache[key] = _poisson_weights(0.5 * lam)
            return cache[key]

        def advance(P: np.ndarray, tau: float, rho: float, p_min: float, p_max: float) -> None:
            p_hi = max(eq.p_in, p_max)
            p_lo = min(eq.p_out, p_min)
            value_range = max(p_hi - p_lo, 1e-300)
            # the exact solution cannot leave [lo, hi] (the PDE knows its physics: the
            # compaction source with the absolute pressure allows P down to −P0)
            bounds = getattr(eq, "invariant_bounds", None)
            if bounds is not None:
                lo, hi = bounds(p_min, p_max)
            elif "compaction" in eq.terms:
                lo, hi = -math.inf, math.inf
            else:
                lo, hi = p_lo, p_hi
            use_cheb = self.method in ("auto", "chebyshev")
            # only the generic (possibly non-symmetric) rate can need a second attempt
            backup = P.copy() if self.method == "auto" and not fast else None
            if use_cheb:
                lam = rho * tau
                coeffs, tails, accumulated = coefficients("chebyshev", lam)
                # mode amplitudes are at most the value range: pick m so that the
                # error summed over any number of such intervals meets the target
                ok = np.nonzero(accumulated * value_range <= target)[0]
                m = int(ok[0]) if ok.size else len(coeffs) - 1
                spread, clipped = propagator.chebyshev(P, rho, coeffs, m, lo, hi)
                estimate = tails[m] * max(2.0 * value_range, spread)
                grew = not (spread <= _GROWTH_LIMIT * value_range)
                if grew and (backup is None or math.isnan(spread)):
                    if math.isnan(spread) or self.method == "auto":
                        raise FloatingPointError(
                            "the exponential solver produced NaN; check the state, the "
                            "diffusivity and the velocity for non-finite values"
                        )
                    raise FloatingPointError(
                        f"Chebyshev iterates grew to {spread:.3g} Pa against a value range "
                        f"of {value_range:.3g} Pa: the rate's spectrum is not in "
                        f"[-{rho:.3g}, 0] 1/s (strong advection or a compaction source); "
                        "use method='auto' or 'uniformization'"
                    )
                info["rate_evaluations"] += m
                info["degree_max"] = max(info["degree_max"], m)
                if not grew:
                    _record(info, estimate / eq.p_in, clipped / eq.p_in,
                            accumulated[m] * value_range / eq.p_in)
                    return
                P[...] = backup
            # uniformisation: needs ρ ≥ 2 max|a_ii| so that X is non-negative
            rho_u = max(rho, 2.0 * propagator.max_diagonal())
            lam = rho_u * tau
            weights, k0, tails = coefficients("poisson", lam)
            # |x^k − 1| ≤ 2 and the same split at u = 1 as for Chebyshev: the
            # accumulated error is below 2/(1 − 1/e) · tail (k/λ < 1 for the weights)
            accumulated = (2.0 / (1.0 - math.exp(-1.0))) * tails
            ok = np.nonzero(accumulated * value_range <= target)[0]
            m = int(ok[0]) if ok.size else len(weights) - 1
            spread, clipped = propagator.poisson(P, rho_u, weights, k0, m, lo, hi)
            if not np.isfinite(spread) or not np.all(np.isfinite(P)):
                raise FloatingPointError("uniformisation produced non-finite pressure")
            estimate = tails[m] * max(2.0 * value_range, spread)
            info["rate_evaluations"] += m
            info["degree_max"] = max(info["degree_max"], m)
            info["uniformization_intervals"] += 1
            _record(info, estimate / eq.p_in, clipped / eq.p_in,
                    accumulated[m] * value_range / eq.p_in)

        def stepper(state, t_start: float, t_end: float) -> float:
            interval = float(t_end - t_start)
            if interval <= 0:
                return t_start
            # py-pde's data is a view into an array with ghost cells; the sweeps want a
            # contiguous copy, made in the same pass as the mask and the value range
            finite, p_min, p_max = _sweeps.load_state(state.data, P, eq.channel_mask,
                                                      float(eq.p_in))
            if not finite:
                raise ValueError(f"the state holds NaN or infinite pressure at t = {t_start} s")
            propagator.refresh()
            rho = float(eq.stiffness())
            info["stiffness_max"] = max(info["stiffness_max"], rho)
            chunks = max(1, math.ceil(rho * interval / self.max_lambda))
            if max_interval is not None:
                chunks = max(chunks, math.ceil(interval / max_interval * (1 - 1e-12)))
            tau = interval / chunks
            n_threads = self._threads(P.size)
            info["threads_frames"][n_threads] = info["threads_frames"].get(n_threads, 0) + 1
            info["threads_max"] = max(info["threads_max"], n_threads)
            propagator.threads = n_threads
            budget_before = int(threads.thread_budget[0])
            threads.thread_budget[0] = n_threads  # read by the PDE's compiled rate
            try:
                with threads.use_threads(n_threads):
                    for chunk in range(chunks):
                        if chunk:
                            p_min, p_max = float(P.min()), float(P.max())
                        advance(P, tau, rho, p_min, p_max)
                        info["steps"] += 1
            finally:
                threads.thread_budget[0] = budget_before
            state.data[...] = P
            return t_end

        return stepper

    def _threads(self, n_cells: int) -> int:
        """Threads for the next interval: the user's choice, or what is free now."""
        if self.parallel is None:
            return threads.choose_threads(n_cells)
        return nb.get_num_threads() if self.parallel else 1


# ----------------------------------------------------------------------------------
def _record(info: dict, estimate: float, clipped: float, accumulated: float) -> None:
    info["estimated_error"] = max(info["estimated_error"], estimate)
    info["estimated_error_accumulated"] = max(info["estimated_error_accumulated"], accumulated)
    info["estimated_error_sum"] += estimate
    info["clipped_max"] = max(info["clipped_max"], clipped)


def _poisson_weights(mu: float):
    """Poisson weights ``p_k`` of mean mu, first index worth keeping and tails."""
    sd = math.sqrt(max(mu, 1.0))
    k_max = int(math.ceil(mu + 12.0 * sd + 40))
    k = np.arange(k_max + 1)
    weights = poisson.pmf(k, mu)
    weights[weights < 1e-30] = 0.0
    nonzero = np.nonzero(weights)[0]
    k0 = int(nonzero[0]) if nonzero.size else 0
    tails = poisson.sf(k, mu)  # P(K > k)
    return weights, k0, tails


def _check_pde(eq) -> None:
    needed = ("cell", "p_in", "p_out", "terms", "stiffness", "make_rate_kernel",
              "enforce_mask", "channel_mask", "diffusivity_value")
    missing = [name for name in needed if not hasattr(eq, name)]
    if missing:
        raise TypeError(
            "the exponential solver needs a PorePressurePDE (or an equation with "
            f"{', '.join(needed)}); {type(eq).__name__} lacks {', '.join(missing)}"
        )
    if getattr(eq, "nonlinear", False) or any("nonlinear" in t for t in eq.terms):
        raise ValueError(
            "the exponential solver needs a rate that is affine in P; the nonlinear "
            "(ideal-gas) form eq:presseq is not, use nonlinear=False or another solver"
        )


def _check_state(eq, state) -> None:
    data = getattr(state, "data", None)
    if data is None or data.shape != tuple(eq.cell.shape):
        shape = None if data is None else data.shape
        raise ValueError(
            f"the state must be a ScalarField on the cell's grid {tuple(eq.cell.shape)}, "
            f"got data of shape {shape}"
        )
    if not np.issubdtype(data.dtype, np.floating):
        raise TypeError(f"the state's data must be real floating point, got {data.dtype}")


class _DiffusionPropagator:
    """Fused sweeps for ``D∇²P`` with uniform D (the paper's model)."""

    def __init__(self, eq, parallel: bool = False, single: bool = False):
        self.eq = eq
        self.single = bool(single)
        self.shape = eq.cell.shape
        dx, dy = eq.cell.spacings
        self.idx2, self.idy2 = 1.0 / dx**2, 1.0 / dy**2
        # the stepper sets the count before each interval; `parallel` is for direct use
        self.threads = nb.get_num_threads() if parallel else 1
        self.mask = np.zeros(self.shape, dtype=np.bool_)
        self.extra = np.zeros(self.shape)
        self.work = tuple(np.empty(self.shape) for _ in range(3))
        # float32 copies of the state and of the two recurrence vectors (``single``)
        self.work32 = tuple(np.empty(self.shape if single else (0, 0), dtype=np.float32)
                            for _ in range(3))
        # the masked and the channel-edge cells as flat indices, listed once per mask
        # (heads of these buffers: n_masked and n_edges entries)
        n = self.mask.size
        self._masked = np.empty(n, dtype=np.int64)
        self._edges = np.empty(n, dtype=np.int64)
        self._edge_extra = np.empty(n)
        self._saved = np.empty(n)
        self._edge_extra32 = np.empty(n if single else 0, dtype=np.float32)
        self._saved32 = np.empty(n if single else 0, dtype=np.float32)
        self.n_masked = 0
        self.n_edges = 0
        self._version: int | None = None
        # diagonal of the plain stencil per cell [1/m²]: 1/h² per face, 2/dx² on the
        # Dirichlet x faces, none on the sealed walls
        nx, ny = self.shape
        base = np.zeros(self.shape)
        base += 2.0 * self.idx2
        if nx > 1:
            base[0] += self.idx2
            base[-1] += self.idx2
        else:
            base += 2.0 * self.idx2
        if ny > 1:
            base += 2.0 * self.idy2
            base[:, 0] -= self.idy2
            base[:, -1] -= self.idy2
        self.base_diagonal = base
        self.refresh()
        _verify_stencil(eq, self)

    def refresh(self) -> None:
        """Read the PDE's mask, edge terms and D (the copies only after a change)."""
        self.d = self.eq.diffusivity_value
        version = getattr(self.eq, "_mask_version", None)
        if version is not None and version == self._version:
            return
        np.copyto(self.mask, self.eq.channel_mask)
        np.copyto(self.extra, getattr(self.eq, "edge_extra", 0.0))
        self.n_masked, self.n_edges = _sweeps.sparse_cells_into(
            self.mask, self.extra, self._masked, self._edges, self._edge_extra)
        if self.single:
            self._edge_extra32[: self.n_edges] = self._edge_extra[: self.n_edges]
        self._version = version

    def rate(self, P: np.ndarray) -> np.ndarray:
        """dP/dt of P through the fused sweep (P must hold p_in in the mask)."""
        out = np.zeros(self.shape)
        acc = np.zeros(self.shape)
        _sweeps.sweep_serial(P, out, acc, self.mask, self.extra, self.d, 1.0, 0.0, 0.0,
                             self.eq.p_in, self.eq.p_out, self.idx2, self.idy2)
        return out - P

    def max_diagonal(self) -> float:
        """``max |a_ii|`` [1/s] over the free cells, the channel edges included."""
        free = ~self.mask
        if not free.any():
            return 0.0
        return self.d * float((self.base_diagonal + self.extra)[free].max())

    def chebyshev(self, P, rho, coeffs, m, lo, hi):
        n_m, n_e = self.n_masked, self.n_edges
        if self.single:
            v, a, b = self.work32
            return _sweeps.chebyshev_diffusion_single(
                P, v, a, b, self._masked[:n_m], self._edges[:n_e], self._edge_extra32[:n_e],
                self._saved32[:n_m], 2.0 * self.d / rho, coeffs, m, self.eq.p_in,
                self.eq.p_out, self.idx2, self.idy2, lo, hi, self.threads, _DEPTH, _CHUNK)
        a, b, acc = self.work
        return _sweeps.chebyshev_diffusion(
            P, a, b, acc, self._masked[:n_m], self._edges[:n_e], self._edge_extra[:n_e],
            self._saved[:n_m], 2.0 * self.d / rho, coeffs, m, self.eq.p_in, self.eq.p_out,
            self.idx2, self.idy2, lo, hi, self.threads, _DEPTH, _CHUNK)

    def poisson(self, P, rho, weights, k0, m, lo, hi):
        a, b, acc = self.work
        return _sweeps.poisson_diffusion(
            P, a, b, acc, self.mask, self.extra, 2.0 * self.d / rho, weights, k0, m, self.eq.p_in,
            self.eq.p_out, self.idx2, self.idy2, lo, hi, self.threads > 1)


class _GenericPropagator:
    """Sweeps around the PDE's own compiled rate (advection, compaction, D fields)."""

    def __init__(self, eq):
        self.eq = eq
        self.shape = eq.cell.shape
        self.kernel = eq.make_rate_kernel()
        self.work = tuple(np.empty(self.shape) for _ in range(4))
        self._diag: float | None = None
        self.threads = 1  # the compiled rate reads threads.thread_budget itself

    def refresh(self) -> None:
        self._diag = None  # velocity, D or mask may have changed since the last call

    def rate(self, P: np.ndarray) -> np.ndarray:
        out = np.empty(self.shape)
        self.kernel(P, out)
        return out

    def max_diagonal(self) -> float:
        """``max |∂r_i/∂P_i|`` by probing the affine rate with five interleaved combs.

        Cells with the same ``(i + 2j) mod 5`` are never neighbours in a 5-point
        stencil, so one probe per class yields the diagonal of all its cells.
        """
        if self._diag is None:
            nx, ny = self.shape
            i, j = np.indices(self.shape)
            colour = (i + 2 * j) % 5
            base = self.rate(np.zeros(self.shape))
            diag = np.zeros(self.shape)
            for c in range(5):
                probe = (colour == c).astype(float)
                diag[probe > 0] = (self.rate(probe) - base)[probe > 0]
            self._diag = float(np.abs(diag).max())
        return self._diag

    def chebyshev(self, P, rho, coeffs, m, lo, hi):
        w0, wb, acc, rate = self.work
        s = 2.0 / rho
        acc[...] = coeffs[0] * P
        if m == 0:
            return _sweeps.finish(P, P, acc, 1.0 - coeffs[0], lo, hi)
        self.kernel(P, rate)
        wb[...] = 0.0
        _sweeps.chebyshev_combine(P, rate, wb, acc, s, 1.0, 0.0, coeffs[1])
        w0[...] = P
        cur, old = wb, w0
        for k in range(2, m + 1):
            self.kernel(cur, rate)
            _sweeps.chebyshev_combine(cur, rate, old, acc, s, 2.0, 1.0, coeffs[k])
            cur, old = old, cur
        return _sweeps.finish(P, cur, acc, 1.0 - float(np.sum(coeffs[: m + 1])), lo, hi)

    def poisson(self, P, rho, weights, k0, m, lo, hi):
        w, _, acc, rate = self.work
        s = 2.0 / rho
        w[...] = P
        acc[...] = weights[0] * P if k0 == 0 else 0.0
        for k in range(1, m + 1):
            self.kernel(w, rate)
            _sweeps.poisson_combine(w, rate, acc, s, weights[k] if k >= k0 else 0.0)
        return _sweeps.finish(P, w, acc, 1.0 - float(np.sum(weights[k0 : m + 1])), lo, hi)


def _verify_stencil(eq, propagator: _DiffusionPropagator) -> None:
    """Check the fused stencil against the PDE's own reference rate on a test field.

    Cheap (one numpy rate on the grid) and guards against the PDE's discretisation
    changing under the fused kernel.
    """
    rng = np.random.default_rng(0)
    P = rng.uniform(eq.p_out, eq.p_in, size=propagator.shape)
    eq.enforce_mask(P)
    from pde import ScalarField

    expected = eq.evolution_rate(ScalarField(eq.cell.grid, P)).data
    got = propagator.rate(P)
    scale = np.abs(expected).max() + 1e-300
    if not np.allclose(got, expected, rtol=1e-9, atol=1e-9 * scale):
        err = np.abs(got - expected).max() / scale
        raise RuntimeError(
            "the fused diffusion stencil of the exponential solver disagrees with the "
            f"PDE's rate (relative difference {err:.2e}); the discretisation changed"
        )

