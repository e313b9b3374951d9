"""Pressure profiles, characteristic depths and gradients against independent references."""

import math

import numpy as np
import pytest
import xarray as xr
from scipy.optimize import brentq

from pde_granular import HeleShawCell, analytic_pressure_1d
from pde_granular.analysis import (
    characteristic_depth,
    depth_analysis,
    gradient_magnitude,
    pressure_gradient,
    rigid_reference_depths,
    width_averaged_profile,
)

L, D, P_IN = 0.7, 0.32, 2e5


def brentq_depth(t):
    """Independent root of P(s, t) = p_in / e of the analytic 1-D solution."""
    f = lambda s: float(analytic_pressure_1d(s, t, L, D, P_IN)) - P_IN / math.e
    return brentq(f, 1e-12, L, xtol=1e-12)


@pytest.mark.parametrize("t", [1e-4, 1e-3, 1e-2, 0.1, 0.5, 2.0])
def test_rigid_reference_depth_matches_brentq_root(t):
    s_d, s_l = rigid_reference_depths([t], L, D, P_IN)
    assert s_d[0] == pytest.approx(brentq_depth(t), abs=1e-6 * L)
    assert s_l == pytest.approx(L * (1 - 1 / math.e))


def test_depth_from_grid_field_matches_brentq_root():
    """Full path: 2-D field on the cell-centred grid -> P_x -> s."""
    cell = HeleShawCell(spacing=2e-3)
    for t in (1e-3, 0.05, 0.5):
        p1d = analytic_pressure_1d(cell.x, t, L, D, P_IN)
        field = np.repeat(p1d[:, None], cell.shape[1], axis=1)
        prof = width_averaged_profile(field)
        np.testing.assert_allclose(prof, p1d)
        s = characteristic_depth(prof, cell.x, P_IN)
        # linear interpolation on a 2 mm grid: error well below a cell
        assert s == pytest.approx(brentq_depth(t), abs=0.2e-3)


def test_depth_difference_decays_on_tau():
    tau = L**2 / (2 * D)
    times = np.array([0.01, 0.1, 1.0, 1.5, 2.0]) * tau
    s_d, s_l = rigid_reference_depths(times, L, D, P_IN)
    diff = s_l - s_d
    assert np.all(np.diff(diff) < 0) and np.all(diff > 0)
    assert diff[0] > 0.5 * s_l  # far from steady state at t << tau
    assert diff[2] < 0.05 * s_l  # relaxed within a few percent at t = tau
    # late times: single slowest mode exp(-pi^2 D t / L^2) = exp(-(pi^2 / 2) t / tau)
    rate = -np.log(diff[4] / diff[3]) / (times[4] - times[3])
    assert rate * tau == pytest.approx(math.pi**2 / 2, rel=0.02)


def test_characteristic_depth_edge_cases():
    x = np.array([1.0, 2.0, 3.0])
    assert characteristic_depth([0.9, 0.5, 0.1], x, 1.0, level=0.5) == pytest.approx(2.0)
    assert np.isnan(characteristic_depth([0.9, 0.6, 0.55], x, 1.0, level=0.5))  # never reached
    # below the level already in the first cell: crossing between the inlet face and x[0]
    assert characteristic_depth([0.0, 0.0, 0.0], x, 1.0, level=0.5) == pytest.approx(0.5)
    assert np.isnan(characteristic_depth([0.0, 0.0, 0.0], x, 1.0, include_inlet=False))
    many = characteristic_depth(np.array([[0.9, 0.5, 0.1], [0.9, 0.9, 0.9]]), x, 1.0, level=0.5)
    assert many[0] == pytest.approx(2.0) and np.isnan(many[1])
    with pytest.raises(ValueError, match="profile"):
        characteristic_depth([1.0, 0.5], x, 1.0)
    with pytest.raises(ValueError, match="p_in"):
        characteristic_depth([1.0, 0.5, 0.1], x, -1.0)


def test_gradient_matches_pypde_operator_with_same_boundary_conditions():
    cell = HeleShawCell(length=0.04, width=0.02, spacing=(2e-3, 1e-3))
    from pde import ScalarField

    rng = np.random.default_rng(3)
    field = ScalarField(cell.grid, rng.normal(size=cell.shape) * 1e3)
    bc = cell.boundary_conditions(P_IN, 0.0)
    expected = field.gradient(bc).data
    gx, gy = pressure_gradient(field, cell.spacings, P_IN, 0.0)
    np.testing.assert_allclose(gx, expected[0], rtol=1e-12, atol=1e-6)
    np.testing.assert_allclose(gy, expected[1], rtol=1e-12, atol=1e-6)


def test_gradient_of_linear_steady_profile_is_exact_up_to_the_faces():
    cell = HeleShawCell(length=0.1, width=0.04, spacing=2e-3)
    p = P_IN * (1 - cell.x[:, None] / cell.length) * np.ones(cell.shape)
    gx, gy = pressure_gradient(p, cell.spacings, P_IN)
    np.testing.assert_allclose(gx, -P_IN / cell.length, rtol=1e-12)
    np.testing.assert_allclose(gy, 0.0, atol=1e-6)
    mask = np.zeros(cell.shape, bool)
    mask[:3, 5:8] = True
    mag = gradient_magnitude(p, cell.spacings, P_IN, channel_mask=mask)
    assert np.isnan(mag[mask]).all() and np.isfinite(mag[~mask]).all()
    # a time axis in front is kept
    gx2, _ = pressure_gradient(np.stack([p, 2 * p]), cell.spacings, P_IN)
    assert gx2.shape == (2,) + cell.shape


def test_depth_analysis_on_dataset():
    cell = HeleShawCell(length=0.7, width=0.02, spacing=2e-3)
    times = np.array([1e-3, 1e-2, 0.1])
    p = analytic_pressure_1d(cell.x[None, :], times[:, None], L, D, P_IN)
    p = np.repeat(p[:, :, None], cell.shape[1], axis=2)
    lap = np.broadcast_to(P_IN * (1 - cell.x[None, :, None] / L), p.shape)
    ds = xr.Dataset(
        {"pressure": (("time", "x", "y"), p), "laplace_pressure": (("time", "x", "y"), lap)},
        coords={"time": times, "x": cell.x, "y": cell.y}, attrs={"p_in": P_IN},
    )
    out = depth_analysis(ds)
    for k, t in enumerate(times):
        assert float(out["depth_diffusing"][k]) == pytest.approx(brentq_depth(t), abs=0.2e-3)
    np.testing.assert_allclose(out["depth_laplace"], L * (1 - 1 / math.e), atol=1e-9)
    assert out["depth_difference"].attrs["units"] == "m"
    with pytest.raises(KeyError, match="p_in"):
        depth_analysis(ds.assign_attrs(p_in=None).drop_attrs())


def test_pressure_analysis_tracker_in_a_pypde_run(tmp_path):
    """Live s_D of a diffusing run against the analytic root; Laplace from a callable."""
    import pde
    from pde.trackers.base import TrackerBase

    from trackers.analysis_trackers import PressureAnalysisTracker

    length, d, p_in = 0.1, 0.01, 1e5
    cell = HeleShawCell(length=length, width=8e-3, spacing=2e-3)
    eq = pde.DiffusionPDE(diffusivity=d, bc=cell.boundary_conditions(p_in))
    steady = p_in * (1 - cell.x[:, None] / length) * np.ones(cell.shape)
    seen = []

    def laplace(mask):
        seen.append(mask)
        return steady

    path = tmp_path / "profiles.nc"
    tracker = PressureAnalysisTracker(path, p_in=p_in, laplace=laplace, interrupts=10e-3)
    # explicit Euler at D dt / dx^2 = 0.125
    eq.solve(pde.ScalarField(cell.grid, 0.0), t_range=0.1, dt=5e-5, solver="euler",
             backend="numpy", tracker=[tracker])
    ds = xr.open_dataset(path)
    assert seen and seen[0] is None  # no pde given: the callable gets no mask
    for t, s in zip(ds["time"].values[1:], ds["depth_diffusing"].values[1:]):
        f = lambda x: float(analytic_pressure_1d(x, t, length, d, p_in)) - p_in / math.e
        assert s == pytest.approx(brentq(f, 1e-12, length), abs=0.5e-3)
    np.testing.assert_allclose(ds["depth_laplace"], length * (1 - 1 / math.e), atol=1e-12)
    diff = ds["depth_difference"].values[1:]
    assert np.all(np.diff(diff) < 0)  # relaxes towards steady state
    assert ds["pressure_profile"].attrs["units"] == "Pa"
    assert ds.attrs["p_in"] == p_in
    live = tracker.dataset()
    np.testing.assert_allclose(live["depth_diffusing"], ds["depth_diffusing"])
    ds.close()
    # it needs arguments, so it is not registered by name; without p_in it fails clearly
    with pytest.raises(ValueError, match="pressure_analysis"):
        TrackerBase.from_data("pressure_analysis")
    blank = PressureAnalysisTracker()
    with pytest.raises(ValueError, match="p_in"):
        blank.initialize(pde.ScalarField(cell.grid, 0.0))


def test_pressure_analysis_tracker_takes_p_in_and_mask_from_the_pde():
    import pde

    from trackers.analysis_trackers import PressureAnalysisTracker

    cell = HeleShawCell(length=0.1, width=8e-3, spacing=2e-3)

    class StandInPDE:  # the attributes the tracker reads from PorePressurePDE
        p_in = 5e4
        channel_mask = np.zeros(cell.shape, bool)

    got = []
    steady = 5e4 * (1 - cell.x[:, None] / cell.length) * np.ones(cell.shape)
    tracker = PressureAnalysisTracker(pde=StandInPDE(),
                                      laplace=lambda m: got.append(m) or steady)
    field = pde.ScalarField(cell.grid, steady)
    tracker.initialize(field)
    tracker.handle(field, 1e-3)
    assert got[0] is StandInPDE.channel_mask
    ds = tracker.dataset()
    # steady field in both slots: s_L = s_D, both at the linear profile's root
    assert float(ds["depth_difference"][0]) == pytest.approx(0.0, abs=1e-12)
    assert float(ds["depth_diffusing"][0]) == pytest.approx(0.1 * (1 - 1 / math.e), abs=1e-9)
    with pytest.raises(ValueError, match="laplace"):
        bad = PressureAnalysisTracker(p_in=1.0, laplace=lambda m: np.zeros((3, 3)))
        bad.initialize(field)
        bad.handle(field, 0.0)
