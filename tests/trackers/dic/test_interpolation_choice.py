"""The DIC's interpolation default: speckle size measured per image, order from it.

Truth: speckle images rendered in closed form (pixel-integrated Gaussian spots at
shifted centres, :func:`pde_granular.virtual.render_speckles`), never interpolated.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pde_granular.virtual import render_speckles, speckle_pattern
from trackers.dic import SplineImage, correlate
from trackers.dic.bspline import (
    QUINTIC_BELOW_RADIUS,
    choose_interpolation,
    interpolation_order,
    speckle_radius,
)

SHIFT = (0.35, -0.25)


def speckles(sigma, shape=(200, 200), displacement=None, seed=5, **kw):
    pattern = speckle_pattern(shape, density=0.1 / sigma**2, sigma=sigma, seed=seed)
    return render_speckles(pattern, shape, displacement, **kw)


@pytest.mark.parametrize("sigma", [1.0, 1.5, 2.5, 4.0])
def test_speckle_radius_of_rendered_spots(sigma):
    # the pixel area adds 1/12 px² to σ² (see the renderer's own test)
    expected = math.sqrt(sigma**2 + 1 / 12)
    assert speckle_radius(speckles(sigma)) == pytest.approx(expected, rel=0.06)


def test_speckle_radius_limits():
    assert speckle_radius(np.full((10, 10), 3.0)) == math.inf
    noise = np.random.default_rng(0).normal(size=(200, 200))
    assert speckle_radius(noise) < 0.5  # no correlation between neighbours
    with pytest.raises(ValueError, match="2-D"):
        speckle_radius(np.ones(5))


def test_auto_order_follows_the_speckle_size():
    fine, coarse = speckles(1.0), speckles(2.5)
    assert choose_interpolation(fine) == "quintic"
    assert choose_interpolation(coarse) == "bicubic"
    assert interpolation_order("auto", fine) == 5
    assert interpolation_order("auto", coarse) == 3
    assert SplineImage(fine, "auto").order == 5 and SplineImage(coarse, "auto").order == 3
    assert SplineImage(fine).order == 3  # the default is bicubic
    with pytest.raises(ValueError, match="image"):
        interpolation_order("auto")
    assert 1.0 < QUINTIC_BELOW_RADIUS < 2.5


def test_auto_on_fine_speckle_removes_the_bicubic_bias():
    """σ = 1 px, noise-free: bicubic (the default) is biased by a few 1e-3 px, "auto" is not."""
    ref = speckles(1.0, seed=7)
    moved = speckles(1.0, seed=7, displacement=SHIFT)
    kw = dict(subset_radius=20, step=8, initial_guess=SHIFT)
    default = correlate(ref, moved, interpolation="auto", **kw)
    cubic = correlate(ref, moved, **kw)
    assert cubic.attrs["interpolation"] == "bicubic"
    assert default.attrs["interpolation"] == "quintic"

    def worst_bias(res):
        return max(abs(float(np.nanmean(res.u)) - SHIFT[0]), abs(float(np.nanmean(res.v)) - SHIFT[1]))

    assert worst_bias(cubic) > 2e-3
    assert worst_bias(default) < 1e-3


def test_spline_reference_keeps_its_order():
    ref = speckles(1.0, shape=(100, 100))
    moved = speckles(1.0, shape=(100, 100), displacement=SHIFT)
    res = correlate(SplineImage(ref, "bicubic"), moved, subset_radius=15, step=20,
                    initial_guess=SHIFT)
    assert res.attrs["interpolation"] == "bicubic"
