"""End to end on a virtual experiment: every stage against the forward model's truth.

The targets are those of the main job: channel mask IoU ≥ 0.98, DIC displacement
RMS ≤ 0.02 px where the beads rest, compaction front within 1 cm of the true one. The
pressure truth is the forward model's own (a grid twice as fine, a porosity field,
advection and compaction, another integrator), so the analysis pressure is held to
its real error. The default analysis drops the transport terms, and the truth's
compaction term of the Bingham flow acts like an extra diffusivity as large as D in the
mobilised zone (measured RMS error 0.18 p_in on this scene and on the default one).
The bound is 0.25 p_in.
"""

import pytest

from pde_granular.app.pipeline import run_scene
from pde_granular.app.scenes import load_scene


def _check_targets(truth: dict) -> None:
    assert truth["mask_iou_min"] >= 0.98
    assert truth["pressure_error_rms"] <= 0.25
    assert truth["pressure_truth_refinement"] == 2
    assert truth["dic_rms_still_px"] <= 0.02
    assert truth["front_frames"] >= 10
    assert truth["front_error_max_m"] <= 0.01


def test_small_virtual_experiment_meets_every_target(tmp_path):
    # the default scene's camera and subsets on a shorter cell and film
    scene = load_scene(None, cell__length=0.3, cell__width=0.16, time__n_frames=40,
                       analyses__figures=False, analyses__laplace=False,
                       analyses__profiles=False, analyses__rheology=False)
    result = run_scene(scene, tmp_path, progress=False)
    _check_targets(result.measurements["truth"])


@pytest.mark.slow
def test_default_scene_meets_every_target(tmp_path):
    result = run_scene(load_scene(None), tmp_path, progress=False)
    _check_targets(result.measurements["truth"])

