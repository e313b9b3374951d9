"""The poured packing of the forward model: its spread of solid fraction and what it does.

The statistics are checked against the Gaussian they are drawn from; the spread's
effect (the cells of the planar interface's first row do not all open in one frame)
against the same run poured uniform, the default.
"""

import numpy as np
import pytest

from pde_granular.material import INITIAL_SOLID_FRACTION
from pde_granular.virtual.compressibility import compaction_fluxes
from pde_granular.virtual.experiment import (DEFAULT_SOLID_FRACTION_SPREAD, poured_packing,
                                             restrict, run_virtual_experiment)
from pde_granular.virtual.granular_flow import _apply


def test_spread_is_per_patch_and_independent_of_the_grid():
    rng = np.random.default_rng(3)
    patch = poured_packing((400, 400), (2.5e-3, 2.5e-3), 0.44, 0.02, rng)
    assert patch.mean() == pytest.approx(0.44, abs=4 * 0.02 / 400)
    # the sd of a Gaussian cut at 3 sd is 0.9865 of the uncut one
    assert patch.std() == pytest.approx(0.02 * 0.9865, rel=0.02)
    assert np.abs(patch - 0.44).max() <= 3 * 0.02 + 1e-15
    # on a grid twice as fine each cell varies twice as much, and four of them
    # averaged over a patch vary as one patch does
    fine = poured_packing((800, 800), (1.25e-3, 1.25e-3), 0.44, 0.02, rng)
    assert fine.std() == pytest.approx(2 * 0.02 * 0.9865, rel=0.02)
    assert restrict(fine, 2).std() == pytest.approx(0.02 * 0.9865, rel=0.03)
    assert np.all(poured_packing((3, 4), (1e-3, 1e-3), 0.5, 0.0, rng) == 0.5)


SMALL = dict(p_in=250e3, n_frames=24, length=0.1, width=0.08, spacing=5e-3,
             image_shape=(32, 40), pixel_size=None, seed=2, progress=False,
             write_frames=False)


def _largest_first_row_opening(exp) -> tuple[int, int]:
    """Cells of the first row (x index 0) opened in one frame at most, and its width."""
    first_row = exp.channel_masks[:, 0, :]
    opened = np.diff(first_row.sum(axis=1))
    return int(opened.max()), first_row.shape[1]


def test_a_spread_packing_opens_the_first_row_over_several_frames(tmp_path):
    uniform = run_virtual_experiment(tmp_path / "uniform", **SMALL)
    assert uniform.parameters["solid_fraction_spread"] == DEFAULT_SOLID_FRACTION_SPREAD == 0
    poured = run_virtual_experiment(tmp_path / "poured", solid_fraction_spread=0.02, **SMALL)
    rho0 = poured.solid_fraction[0]
    assert rho0.std() > 0.01 and np.all(uniform.solid_fraction[0] == INITIAL_SOLID_FRACTION)
    most, width = _largest_first_row_opening(uniform)
    assert most == width  # the uniform packing's first row opens in one frame
    # both runs open their first row within the film
    assert uniform.channel_masks[-1][0].all() and poured.channel_masks[-1][0].sum() > width // 2
    # measured: at most 8 of the 32 cells in one frame, the row open over 10 frames
    most, _ = _largest_first_row_opening(poured)
    assert most <= width // 3
    # bead mass conserved to round-off, nothing above random close packing
    mass = poured.solid_fraction.sum(axis=(1, 2))
    np.testing.assert_allclose(mass, mass[0], rtol=1e-12)
    assert poured.solid_fraction.max() <= 0.64 + 1e-12


def test_a_poured_packing_at_rest_does_not_spread():
    """The compaction spreading moves only the beads added to a cell's own poured
    fraction: against the mean, a spread packing at rest would spread everywhere."""
    rng = np.random.default_rng(5)
    dx = (2.5e-3, 2.5e-3)
    rest = poured_packing((40, 30), dx, 0.44, 0.02, rng)
    free = np.zeros(rest.shape, bool)
    kw = dict(diffusivity=0.1, x_first=True)
    fx, fy = compaction_fluxes(rest, free, dx, 1e-3, loose_fraction=rest, **kw)
    assert not fx.any() and not fy.any()
    fx, fy = compaction_fluxes(rest, free, dx, 1e-3, loose_fraction=0.44, **kw)
    assert np.abs(fx).max() > 0
    # ... and so takes beads from cells above the mean down below their own rest
    area = dx[0] * dx[1]
    assert (_apply(rest, fx, fy, area) < rest - 1e-6).any()
    # beads added to one cell spread from it, and no cell falls below its rest
    added = rest.copy()
    added[20, 15] += 0.05
    fx, fy = compaction_fluxes(added, free, dx, 1e-3, loose_fraction=rest, **kw)
    after = _apply(added, fx, fy, area)
    assert after[20, 15] < added[20, 15] - 0.01
    assert np.all(after >= rest - 1e-15)
    assert (after - rest).sum() == pytest.approx(0.05, rel=1e-12)


def test_a_spread_too_large_for_the_packing_is_refused(tmp_path):
    with pytest.raises(ValueError, match="solid_fraction_spread"):
        run_virtual_experiment(tmp_path, solid_fraction_spread=0.1, **SMALL)
    with pytest.raises(ValueError, match="solid_fraction_spread"):
        run_virtual_experiment(tmp_path, solid_fraction_spread=-0.01, **SMALL)
