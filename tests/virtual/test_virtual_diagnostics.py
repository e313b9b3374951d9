"""The pressure physics budget of a forward run against independent replays."""

import numpy as np
import pytest

from pde_granular.geometry import HeleShawCell
from pde_granular.references.crank_nicolson import crank_nicolson_reference
from pde_granular.material import diffusivity
from pde_granular.virtual.diagnostics import pressure_physics_budget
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
    # the replay without transport is the truth's own computation when it had none
    assert out["transport_max"] < 1e-12
    # the beads moved, so the porosity field differs from its mean
    assert out["porosity_field_rms"] > 1e-4
    np.testing.assert_allclose(out["rigid_rms"], out["porosity_field_rms"], rtol=1e-9)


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
