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
