"""The numbers the README's "Convergence" paragraph quotes, each recomputed here.

* ``rigid``: the error of the 2-D solution against ``analytic_pressure_1d`` at 1 ms
  on the default 5 mm and the paper's 2 mm grid, exact in time (exponential solver at
  tolerance 1e-10), and the ratio per halving.
* ``ideal-gas``: how far the linearised profile is from the ideal-gas one at 250 kPa:
  at steady state from the closed form ``(P + P0)² ∝ linear`` (eq:presseq), and the
  largest difference during the transient from the two PDEs on a 1-D 2 mm grid
  (``nonlinear=True`` by explicit Euler at half its stability limit, the linear form
  exactly in time).

* ``tracker``: py-pde's ``crank-nicolson`` at the reference's own step with the
  channel-mask tracker against the independent sparse-LU implementation of eq:C-N,
  20 growing masks on a 30 × 16 grid (the case of
  ``tests/trackers/test_channel_mask.py``), largest difference over the frames.

Run: ``python benchmarks/readme_numbers.py`` (about 1.5 minutes of CPU time).
"""

from __future__ import annotations

import numpy as np

from pde_granular import HeleShawCell, PorePressurePDE, analytic_pressure_1d

D, L = 0.32, 0.7


def rigid_error(spacing: float, t: float = 1e-3, p_in: float = 1e5) -> float:
    """max |P − eq:analytic| / p_in after ``t`` on the paper's cell (exact in time)."""
    cell = HeleShawCell(length=L, width=0.32, spacing=spacing)
    eq = PorePressurePDE(cell, p_in, D)
    state = eq.solve(eq.initial_state(), t_range=t, solver="exponential", tolerance=1e-10,
                     tracker=None)
    exact = analytic_pressure_1d(cell.x, t, L, D, p_in)[:, None]
    return float(np.abs(state.data - exact).max() / p_in)


def ideal_gas_gap(p_in: float = 250e3, p0: float = 1e5, spacing: float = 2e-3,
                  t_end: float = 1.0) -> tuple[float, float, float]:
    """(steady gap, largest transient gap, time of it [s]) between the two forms, / p_in."""
    x = np.linspace(0.0, L, 20001)
    exact = np.sqrt((p_in + p0) ** 2 * (1 - x / L) + p0**2 * (x / L)) - p0
    steady = float(np.abs(exact - p_in * (1 - x / L)).max() / p_in)
    cell = HeleShawCell(length=L, width=spacing, spacing=spacing)
    lin = PorePressurePDE(cell, p_in, D)
    non = PorePressurePDE(cell, p_in, np.full(cell.shape, D), nonlinear=True, p0=p0)
    dt = 0.5 * 2.0 / non.stiffness()
    p_lin, p_non = lin.initial_state(), non.initial_state()
    gap, when, t = 0.0, 0.0, 0.0
    for t_next in np.geomspace(1e-3, t_end, 40):
        p_non = non.solve(p_non, t_range=(t, t_next), dt=dt, solver="euler", backend="numba",
                          tracker=None, adaptive=False)
        p_lin = lin.solve(p_lin, t_range=(t, t_next), solver="exponential", tolerance=1e-10,
                          tracker=None)
        t = t_next
        g = float(np.abs(p_non.data - p_lin.data).max() / p_in)
        if g > gap:
            gap, when = g, t
    return steady, gap, when


def tracker_vs_crank_nicolson(n_frames: int = 20, alpha: float = 0.2, p_in: float = 1e5,
                              frame: float = 1e-3) -> float:
    """max |P_tracker − P_eq:C-N| / p_in over the frames, 20 growing masks at matching steps."""
    from pde import MemoryStorage

    from pde_granular.references.crank_nicolson import crank_nicolson_reference
    from pde_granular.virtual.fingers import growing_finger_masks
    from trackers import ChannelMaskTracker

    cell = HeleShawCell(length=0.06, width=0.032, spacing=2e-3)
    masks = growing_finger_masks(cell.shape, n_frames, seed=1)
    reference = crank_nicolson_reference(cell, p_in, D, masks, frame, alpha=alpha)
    dt = frame / round(frame / (alpha * cell.spacings[0] ** 2 / D))
    eq = PorePressurePDE(cell, p_in, diffusivity=D)
    storage = MemoryStorage()
    eq.solve(eq.initial_state(), t_range=n_frames * frame, dt=dt, solver="crank-nicolson",
             backend="numba", tracker=[ChannelMaskTracker(masks, frame, pde=eq),
                                       storage.tracker(frame)])
    worst = 0.0
    for k in range(n_frames):
        # the record at t_{k+1} already holds the mask of frame k+1
        expected = reference[k].copy()
        if k + 1 < n_frames:
            expected[masks[k + 1]] = p_in
        worst = max(worst, float(np.abs(storage.data[k + 1] - expected).max() / p_in))
    return worst


if __name__ == "__main__":
    e5, e2 = rigid_error(5e-3), rigid_error(2e-3)
    e1 = rigid_error(1e-3)
    print(f"rigid, 1 ms, exact in time: 5 mm {e5:.3g}, 2 mm {e2:.3g}, 1 mm {e1:.3g} p_in "
          f"(2 mm / 1 mm: {e2 / e1:.2f})")
    steady, gap, when = ideal_gas_gap()
    print(f"ideal gas at 250 kPa: linearised profile off by {100 * steady:.1f} % of p_in at "
          f"steady state, {100 * gap:.1f} % at most during the transient (t = {when * 1e3:.3g} ms)")
    print(f"mask tracker + py-pde crank-nicolson against eq:C-N, 20 growing masks, matching "
          f"steps: {tracker_vs_crank_nicolson():.2g} p_in")
