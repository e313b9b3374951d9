"""Order of accuracy of every term of the pore-pressure equation, against exact solutions.

Each test solves one term (or their combination) with the project's solvers on 1-D
cells (``ny = 1``) refined by 3 (Δx = 6, 2, 0.67 mm over L = 9 cm, so the paper's 2 mm
grid is one of them and a cell centre of a coarse grid is a cell centre of every finer
one: a channel mask ending on such a centre is the same Dirichlet boundary on all
grids), measures the max-norm error relative to ``p_in`` and the order
``log(e_coarse/e_fine)/log 3``. The exact solutions are closed forms, a mode series or,
for the combination, ``scipy.integrate.solve_bvp`` at a tolerance far below the
errors measured; none uses the package. The time orders compare py-pde's ``euler``
with the exact solution of the same semi-discrete system (``fv_reference``, or
``solve_ivp`` for the ideal-gas form), so only the time error is left.

Measured orders and errors are listed in README.md (*Convergence*); reproduce with
``pytest -q tests/test_convergence_orders.py``.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_bvp, solve_ivp

import fv_reference as ref
from pde_granular import HeleShawCell, PorePressurePDE, analytic_pressure_1d
from pde_granular.material import ATMOSPHERIC_PRESSURE
import pde_granular.solvers  # noqa: F401 - registers solver="exponential"

P0 = ATMOSPHERIC_PRESSURE
L = 0.09  # m
GRIDS = (15, 45, 135)  # cells along x: Δx = 6, 2, 0.67 mm
SECOND = (1.8, 2.2)
FIRST = (0.8, 1.2)


def cell_of(n: int) -> HeleShawCell:
    return HeleShawCell(length=L, width=L / n, spacing=L / n)


def orders(errors) -> np.ndarray:
    errors = np.asarray(errors)
    return np.log(errors[:-1] / errors[1:]) / np.log(3.0)


def steady(eq, t_end):
    """The state after t_end [s] from rest, exact in time (exponential solver)."""
    return eq.solve(eq.initial_state(), t_range=t_end, solver="exponential",
                    tolerance=1e-11, tracker=None).data[:, 0]


def assert_order(errors, band):
    measured = orders(errors)
    assert band[0] <= measured[-1] <= band[1], (errors, measured)
    return measured


# --- diffusion, flux form with porosity and diffusivity fields -------------------------
def test_flux_form_diffusion_second_order():
    """φ = φ0 e^{βx} and a D field: (1/φ)∇·(φD∇p) = D(p'' + βp') with D uniform.

    The transformation p = e^{−βx/2} u gives u_t = D(u'' − β²u/4) with u = 0 on both
    faces, a sine series; 1/φ inside the divergence would drop βp' (an O(1) error).
    """
    p_in, d, phi0 = 50e3, 0.1, 0.35
    beta = np.log(0.6 / phi0) / L  # φ from 0.35 at the inlet to 0.6 at the outlet
    t = 10e-3

    def exact(x):
        steady_part = p_in * (1 - (1 - np.exp(-beta * x)) / (1 - np.exp(-beta * L)))
        nodes, weights = np.polynomial.legendre.leggauss(400)
        s = 0.5 * L * (nodes + 1)
        u0 = -np.exp(beta * s / 2) * p_in * (1 - (1 - np.exp(-beta * s)) / (1 - np.exp(-beta * L)))
        total = steady_part.copy()
        for k in range(1, 80):
            c = np.sum(weights * u0 * np.sin(k * np.pi * s / L)) * 0.5 * L * 2 / L
            rate = d * ((k * np.pi / L) ** 2 + beta**2 / 4)
            total += np.exp(-beta * x / 2) * c * np.sin(k * np.pi * x / L) * np.exp(-rate * t)
        return total

    errors = []
    for n in GRIDS:
        cell = cell_of(n)
        phi = (phi0 * np.exp(beta * cell.x))[:, None]
        eq = PorePressurePDE(cell, p_in, np.full(cell.shape, d), porosity=phi)
        p = eq.solve(eq.initial_state(), t_range=t, solver="exponential", tolerance=1e-11,
                     tracker=None).data[:, 0]
        errors.append(np.abs(p - exact(cell.x)).max() / p_in)
    assert_order(errors, SECOND)
    assert errors[1] < 1e-3
    # ∇·(D∇p) with 1/φ inside, i.e. plain diffusion here, is a different solution
    plain = analytic_pressure_1d(cell.x, t, L, d, p_in)
    assert np.abs(plain - exact(cell.x)).max() > 1e-2 * p_in


# --- advection, first-order upwind -------------------------------------------------
def test_upwind_advection_first_order():
    """Steady D p'' − v p' = 0, v = 5 m/s: p = p_in (e^Pe − e^{Pe x/L})/(e^Pe − 1).

    Upwinding adds a numerical diffusion v Δx/2, hence first order (by design: it keeps
    the scheme monotone at any cell Péclet number).
    """
    p_in, d, speed = 50e3, 0.1, 5.0
    pe = speed * L / d
    errors = []
    for n in GRIDS:
        cell = cell_of(n)
        v = np.zeros((2,) + cell.shape)
        v[0] = speed
        eq = PorePressurePDE(cell, p_in, d, velocity=v, compaction=False)
        p = steady(eq, 0.15)
        exact = p_in * (np.exp(pe) - np.exp(pe * cell.x / L)) / (np.exp(pe) - 1)
        errors.append(np.abs(p - exact).max() / p_in)
    assert_order(errors, FIRST)


# --- compaction source with the absolute pressure -------------------------------------
def test_absolute_compaction_source_second_order():
    """Steady D p'' − ((p + P0)/φ)∇·v = 0 with ∇·v = −a: q = p + P0 = A cos kx + B sin kx.

    The source lifts the profile 18 % of p_in above the linear one (4 % of it without
    the P0 part); the overpressure-only source would leave the difference as an error
    that does not converge.
    """
    p_in, d, phi, a = 50e3, 0.1, 0.38, 2.5
    k = np.sqrt(a / (phi * d))
    errors, lift = [], 0.0
    for n in GRIDS:
        cell = cell_of(n)
        x = cell.x
        v = np.zeros((2,) + cell.shape)
        v[0] = (a * (L - x))[:, None]
        eq = PorePressurePDE(cell, p_in, d, velocity=v, porosity=phi, advection=False)
        p = steady(eq, 0.25)
        amp = p_in + P0
        q = amp * np.cos(k * x) + (P0 - amp * np.cos(k * L)) / np.sin(k * L) * np.sin(k * x)
        errors.append(np.abs(p - (q - P0)).max() / p_in)
        lift = np.abs(q - P0 - p_in * (1 - x / L)).max() / p_in
    assert lift > 0.1
    assert_order(errors, SECOND)


# --- ideal-gas form with a D field ---------------------------------------------------
def _ideal_gas_steady(x, p_in, beta):
    """(φD P_abs P_abs')' = 0, D ∝ e^{βx}: P_abs² linear in ∫ e^{−βx} dx."""
    f = (1 - np.exp(-beta * x)) / (1 - np.exp(-beta * L))
    return np.sqrt((p_in + P0) ** 2 * (1 - f) + P0**2 * f) - P0


def test_ideal_gas_form_second_order():
    """eq:presseq at p_in = 250 kPa (P_abs varies 3.5x) with D = 0.1 e^{10 x/m} m²/s."""
    p_in, beta = 250e3, 10.0
    errors = []
    for n in GRIDS:
        cell = cell_of(n)
        d = (0.1 * np.exp(beta * cell.x))[:, None]
        eq = PorePressurePDE(cell, p_in, d, porosity=0.45, nonlinear=True)
        dt = 0.15 / np.ceil(0.15 / (1.9 / eq.stiffness()))
        p = eq.solve(eq.initial_state(), t_range=0.15, dt=dt, solver="euler",
                     backend="numba", tracker=None).data[:, 0]
        errors.append(np.abs(p - _ideal_gas_steady(cell.x, p_in, beta)).max() / p_in)
    assert_order(errors, SECOND)
    # the linearised form's steady profile is far away: the test sees the P_abs factor
    f = (1 - np.exp(-beta * cell.x)) / (1 - np.exp(-beta * L))
    assert np.abs(p_in * (1 - f) - _ideal_gas_steady(cell.x, p_in, beta)).max() > 0.1 * p_in


# --- everything together, with a channel held at p_in ------------------------------------
def _combined_problem():
    p_in, phi0, gamma, k0, beta = 50e3, 0.4, 3.0, 0.04, 8.0  # φ = φ0 e^{γx}, φD = k0 e^{βx}
    v0, a = 2.0, 2.5  # v_x = v0 − a x: ∇·v = −a, beads slow down towards the outlet
    x_m = 9e-3  # the channel reaches the cell centre at 9 mm on every grid
    return p_in, phi0, gamma, k0, beta, v0, a, x_m


def _combined_exact(x):
    p_in, phi0, gamma, k0, beta, v0, a, x_m = _combined_problem()

    # (K p')' − φ v p' − (p + P0) ∇·v = 0 as a first-order system in (p, K p')
    def rhs(s, y):
        kk = k0 * np.exp(beta * s)
        phi = phi0 * np.exp(gamma * s)
        return np.vstack([y[1] / kk, phi * (v0 - a * s) * y[1] / kk - (y[0] + P0) * a])

    def bc(ya, yb):
        return np.array([ya[0] - p_in, yb[0]])

    mesh = np.linspace(x_m, L, 400)
    guess = np.vstack([p_in * (L - mesh) / (L - x_m), -k0 * p_in / (L - x_m) + 0 * mesh])
    sol = solve_bvp(rhs, bc, mesh, guess, tol=1e-10, max_nodes=200000)
    assert sol.success
    return np.where(x <= x_m, p_in, sol.sol(np.maximum(x, x_m))[0])


def test_combination_with_channel_first_order():
    """Flux form with φ and D fields, upwind advection, absolute source, and a channel.

    The upwind advection sets the order (1); the channel cells hold p_in at their
    centres, which is a second-order Dirichlet boundary at the last one.
    """
    p_in, phi0, gamma, k0, beta, v0, a, x_m = _combined_problem()
    errors = []
    for n in GRIDS:
        cell = cell_of(n)
        x = cell.x
        phi = phi0 * np.exp(gamma * x)
        d = (k0 * np.exp(beta * x) / phi)[:, None]
        v = np.zeros((2,) + cell.shape)
        v[0] = (v0 - a * x)[:, None]
        mask = (x <= x_m * (1 + 1e-9))[:, None]
        eq = PorePressurePDE(cell, p_in, d, porosity=phi[:, None], velocity=v, channel_mask=mask)
        p = steady(eq, 0.4)
        errors.append(np.abs(p - _combined_exact(x)).max() / p_in)
    assert_order(errors, FIRST)


# --- time: explicit Euler ---------------------------------------------------------------
def test_euler_first_order_in_time_for_the_combination():
    """Euler at Δt = 1/2, 1/4, 1/8 of its limit on the 2 mm grid, 5 ms from rest,
    against the exact semi-discrete solution (expm of the independent reference)."""
    p_in, phi0, gamma, k0, beta, v0, a, x_m = _combined_problem()
    cell = cell_of(45)
    x = cell.x
    nx, ny = cell.shape
    phi = (phi0 * np.exp(gamma * x))[:, None]
    d = (k0 * np.exp(beta * x))[:, None] / phi
    v = np.zeros((2,) + cell.shape)
    v[0] = (v0 - a * x)[:, None]
    mask = (x <= x_m * (1 + 1e-9))[:, None]
    eq = PorePressurePDE(cell, p_in, d, porosity=phi, velocity=v, channel_mask=mask)
    t_end = 5e-3
    a_mat, b = ref.assemble(nx, ny, L / nx, L / nx, p_in=p_in, diffusivity=d, porosity=phi,
                            mask=mask, velocity=v, divergence=np.full(cell.shape, -a))
    exact = ref.evolve(a_mat, b, np.where(mask, p_in, 0.0), t_end)
    assert_time_order(euler_errors(eq, exact, t_end, p_in), FIRST)


def euler_errors(eq, exact, t_end, p_in):
    """Errors of euler at Δt = 1/2, 1/4, 1/8 of its stability limit 2/ρ."""
    limit = 2.0 / eq.stiffness()
    errors = []
    for fraction in (0.5, 0.25, 0.125):
        steps = int(np.ceil(t_end / (fraction * limit)))
        p = eq.solve(eq.initial_state(), t_range=t_end, dt=t_end / steps, solver="euler",
                     backend="numba", tracker=None).data
        errors.append(np.abs(p - exact).max() / p_in)
    return errors


def assert_time_order(errors, band):
    measured = np.log(np.asarray(errors[:-1]) / errors[1:]) / np.log(2.0)
    assert np.all((measured >= band[0]) & (measured <= band[1])), (errors, measured)
    return measured


def _ideal_gas_rate_1d(p, dx, k, phi, p_in):
    """eq:presseq on a row of cells, written out face by face [Pa/s]."""
    inner = 2 * k[:-1] * k[1:] / (k[:-1] + k[1:]) * (P0 + 0.5 * (p[:-1] + p[1:])) / P0
    flux = np.empty(p.size + 1)  # towards +x, through faces 0 … n
    flux[1:-1] = inner * (p[:-1] - p[1:]) / dx
    flux[0] = k[0] * (p_in + P0) / P0 * (p_in - p[0]) / (dx / 2)
    flux[-1] = k[-1] * (p[-1] - 0.0) / (dx / 2)  # P_abs = P0 on the outlet face
    return (flux[:-1] - flux[1:]) / (dx * phi)


def test_euler_first_order_in_time_for_the_ideal_gas_form():
    """Nonlinear eq:presseq, 2 mm grid, 5 ms from rest, against solve_ivp (Radau)."""
    p_in, beta, phi = 250e3, 10.0, 0.45
    cell = cell_of(45)
    dx = L / 45
    d = 0.1 * np.exp(beta * cell.x)
    eq = PorePressurePDE(cell, p_in, d[:, None], porosity=phi, nonlinear=True)
    t_end = 5e-3
    sol = solve_ivp(lambda t, p: _ideal_gas_rate_1d(p, dx, phi * d, phi, p_in), (0, t_end),
                    np.zeros(45), method="Radau", rtol=1e-11, atol=1e-7 * p_in)
    exact = sol.y[:, -1][:, None]
    assert_time_order(euler_errors(eq, exact, t_end, p_in), FIRST)
