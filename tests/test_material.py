import numpy as np
import pytest

from pde_granular import (
    characteristic_length,
    characteristic_time,
    diffusivity,
    porosity_from_channel_area,
)


def test_diffusivity_matches_paper_values():
    # paper: 3.2e5 mm²/s at φ = 0.56 and 7.4e4 mm²/s at φ = 0.38
    assert diffusivity(0.56) == pytest.approx(0.32, rel=0.01)
    assert diffusivity(0.38) == pytest.approx(0.074, rel=0.01)


def test_diffusivity_closed_form():
    phi = np.array([0.2, 0.5, 0.7])
    expected = (80e-6) ** 2 * phi**2 * 1e5 / (180 * (1 - phi) ** 2 * 1.81e-5)
    np.testing.assert_allclose(diffusivity(phi), expected, rtol=1e-14)


def test_characteristic_scales_match_paper():
    d = 0.32
    assert characteristic_time(0.7, d) == pytest.approx(0.77, rel=0.01)
    assert characteristic_length(1e-3, d) == pytest.approx(25.3e-3, rel=0.005)


def test_porosity_from_channel_area():
    a0 = 0.7 * 0.32
    assert porosity_from_channel_area(0.0, a0) == pytest.approx(0.56)
    # channel of a fifth of the area: solid fraction rises to 0.44/0.8
    assert porosity_from_channel_area(0.2 * a0, a0) == pytest.approx(1 - 0.44 / 0.8)


@pytest.mark.parametrize("phi", [0.0, 1.0, -0.1, 1.5, np.nan])
def test_porosity_outside_unit_interval_is_rejected(phi):
    with pytest.raises(ValueError, match="porosity"):
        diffusivity(phi)


def test_channel_area_too_large_is_rejected():
    with pytest.raises(ValueError, match="channel_area"):
        porosity_from_channel_area(0.6, 1.0)
    with pytest.raises(ValueError, match="channel_area"):
        porosity_from_channel_area(-1.0, 1.0)
