"""The pressure physics budget of a forward run against independent replays."""

import numpy as np
import pytest

from pde_granular.geometry import HeleShawCell
from pde_granular.references.crank_nicolson import crank_nicolson_reference
from pde_granular.material import diffusivity
from pde_granular.virtual.diagnostics import divergence_at_dic_scale, pressure_physics_budget
from pde_granular.virtual.experiment import run_virtual_experiment

KW = dict(p_in=150e3, n_frames=16, length=0.2, width=0.1, spacing=10e-3, refinement=2,
          pixel_size=2.5e-3, threshold_min=2e5, threshold_max=8e5, mobility=5e-7,
          fluidisation_time=0.0, seed=3, progress=False, write_frames=False)


@pytest.fixture(scope="module")
def coupled(tmp_path_factory):
    return run_virtual_experiment(tmp_path_factory.mktemp("coupled"), coupling=True, **KW)


def test_without_coupling_the_transport_part_vanishes(tmp_path):
    exp = run_virtual_experiment(tmp_path, coupling=False, **KW)
    assert exp.channel_masks[-1].any() and np.ptp(exp.solid_fraction[-1][~exp.channel_masks[-1]]) > 0
    out = pressure_physics_budget(exp, factor=1)
    # the replay without transport is the truth's own computation when it had none,
    # up to the float32 of the stored history (2**-24 of values <= p_in: 6e-8 p_in)
    assert out["transport_max"] < 1e-7
    # the beads moved, so the porosity field differs from its mean
    assert out["porosity_field_rms"] > 1e-4
    np.testing.assert_allclose(out["rigid_rms"], out["porosity_field_rms"], rtol=0, atol=1e-7)


def test_transport_part_of_a_coupled_run(coupled):
    out = pressure_physics_budget(coupled)
    assert out["transport_rms"] > 1e-4
    assert out["transport_rms_per_frame"].shape == (coupled.n_frames - 1,)
    # the three parts cannot add up to more than their sum (triangle inequality)
    assert out["rigid_max"] <= out["transport_max"] + out["porosity_field_max"] + 1e-12


def test_rigid_replay_is_the_papers_scheme(coupled):
    """The mean-porosity replay against eq:C-N (the analysis's scheme, other code)."""
    out = pressure_physics_budget(coupled, factor=1, keep_rigid=True)
    masks = coupled.channel_masks
    rho = coupled.solid_fraction
    d = [float(diffusivity(1.0 - rho[k][~masks[k]].mean())) for k in range(coupled.n_frames)]
    cell = HeleShawCell(length=0.2, width=0.1, spacing=5e-3)
    ends = crank_nicolson_reference(cell, KW["p_in"], d, masks, 1e-3, rannacher_steps=2)
    expected = np.zeros_like(ends)
    expected[1:] = ends[:-1]
    expected[masks] = KW["p_in"]
    err = np.abs(out["rigid_pressure"][1:] - expected[1:]) / KW["p_in"]
    # two second-order integrators with their own time steps on the same grid (measured
    # 6e-4 RMS, 6e-3 max); p_in at the channel cells' centres instead of their faces
    # would give 9e-3 RMS
    assert np.sqrt(np.mean(err**2)) < 2e-3
    assert err.max() < 1.5e-2


def _typical_peaks(exp, scale=0.014):
    """Median over frames of each frame's 99.9th percentile of ∇·v at the DIC scale
    [1/s] and of the bead speed [m/s] (the paper's "typical peak")."""
    dx = exp.cell.spacings[0]
    div = [np.percentile(np.abs(divergence_at_dic_scale(exp.velocity[k], exp.channel_masks[k],
                                                        dx, scale)), 99.9)
           for k in range(1, exp.n_frames)]
    speed = [np.percentile(np.hypot(*np.nan_to_num(exp.velocity[k]))[~exp.channel_masks[k]], 99.9)
             for k in range(1, exp.n_frames)]
    return float(np.median(div)), float(np.median(speed))


def test_mobility_ramp_of_the_paper_slows_the_early_bead_flow(tmp_path):
    """The default mobility ramp of eq:alphafit (α_B t / 0.24 s) against the earlier
    10 ms ramp to 1e-6 m²/(Pa s): over the first 40 ms the typical peak ∇·v at the
    14 mm DIC scale falls more than three-fold and the typical peak speed more than
    five-fold (measured 3.3 against 28 1/s and 0.12 against 1.0 m/s; the paper's
    typical peak is 2.5 1/s, appendix A1), and the packing limit holds in both."""
    kw = dict(p_in=200e3, n_frames=41, length=0.7, width=0.32, spacing=10e-3,
              pixel_size=10e-3, seed=1, progress=False, write_frames=False)
    ramped = run_virtual_experiment(tmp_path / "ramp", **kw)
    fast = run_virtual_experiment(tmp_path / "fast", fluidisation_time=0.01, mobility=1e-6, **kw)
    for exp in (ramped, fast):
        assert exp.solid_fraction.max() <= 0.64 + 1e-12
    (div_r, speed_r), (div_f, speed_f) = _typical_peaks(ramped), _typical_peaks(fast)
    assert div_r < div_f / 3
    assert speed_r < speed_f / 5


def test_divergence_at_dic_scale_reads_a_uniform_compaction_and_skips_the_channel():
    # v_x = −c (x − x0): ∇·v = −c everywhere (a box average of a linear field is the
    # field); a channel strip moves nothing, and no reading may straddle it
    dx, c = 2.5e-3, 3.0
    nx, ny = 120, 60
    x = (np.arange(nx) + 0.5) * dx
    v = np.zeros((2, nx, ny))
    v[0] = -c * (x - 0.3)[:, None]
    mask = np.zeros((nx, ny), bool)
    mask[:10] = True
    v[:, mask] = np.nan
    div = divergence_at_dic_scale(v, mask, dx)
    np.testing.assert_allclose(div, -c, rtol=1e-9, atol=1e-9)
    # the cells whose subset (or a neighbour's) reaches the channel or a wall are
    # left out: a footprint of window + 2 cells, `lo` of them before the centre
    window = int(round(0.014 / dx))
    lo = (window + 2) // 2
    hi = window + 2 - lo - 1
    assert div.size == (nx - 10 - lo - hi) * (ny - lo - hi)
    # counting the channel as beads at rest puts |v| / window into its wall
    from scipy import ndimage
    vs = ndimage.uniform_filter(np.nan_to_num(v[0]), window, mode="nearest")
    zero_filled = np.gradient(vs, dx, axis=0)[~mask]
    assert np.abs(zero_filled).max() > 10 * c
