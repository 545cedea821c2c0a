"""Earth model against published WGS 84 values and an independent frame construction."""

import math

import numpy as np
import pytest

from fusion.earth import OMEGA_IE, STANDARD_GRAVITY, EarthModel, normal_gravity
from fusion.errors import FusionError


def test_normal_gravity_wgs84_values():
    # the published pole value, and the independent GRS80 series
    # γ = 9.780327 (1 + 0.0053024 sin²φ - 0.0000058 sin²2φ), whose rounded coefficients leave
    # it 2.1e-6 m/s² from the closed form at 45° (checked at 30 digits)
    assert normal_gravity(math.pi / 2) == pytest.approx(9.8321849378, abs=1e-9)
    for lat_deg in (0.0, 15.0, 30.0, 45.0, 52.0, 60.0, 75.0, 89.0):
        phi = math.radians(lat_deg)
        series = 9.780327 * (1 + 0.0053024 * math.sin(phi) ** 2
                             - 0.0000058 * math.sin(2 * phi) ** 2)
        assert normal_gravity(phi) == pytest.approx(series, abs=3e-6), lat_deg
    # free-air gradient about -3.086e-6 s^-2
    assert (normal_gravity(0.8, 100.0) - normal_gravity(0.8)) / 100.0 == pytest.approx(-3.086e-6,
                                                                                     rel=0.01)


def test_default_is_standard_gravity():
    earth = EarthModel()
    np.testing.assert_allclose(earth.gravity([0.0, 5000.0, -300.0]), [0, 0, STANDARD_GRAVITY])
    np.testing.assert_array_equal(earth.omega_ie_w, np.zeros(3))


@pytest.mark.parametrize("heading_deg", [0.0, 90.0, 237.0])
def test_earth_rate_in_runway_frame(heading_deg):
    lat = 48.0
    earth = EarthModel(latitude_deg=lat, runway_heading_deg=heading_deg, earth_rotation=True)
    w = earth.omega_ie_w
    assert np.linalg.norm(w) == pytest.approx(OMEGA_IE)
    # independent: the landing direction -y_w is heading_deg from north; north in w is then
    # -y_w rotated by -heading about the down axis
    h = math.radians(heading_deg)
    landing = np.array([0.0, -1.0, 0.0])
    right = np.array([1.0, 0.0, 0.0])
    north_w = math.cos(h) * landing - math.sin(h) * right
    expected = OMEGA_IE * (math.cos(math.radians(lat)) * north_w
                           - math.sin(math.radians(lat)) * np.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(w, expected, atol=1e-15)


def test_spherical_gravity_points_to_the_centre():
    earth = EarthModel(latitude_deg=45.0, spherical=True)
    g = earth.gravity([0.0, 4000.0, -200.0])
    tilt = -g[1] / g[2]
    assert tilt == pytest.approx(4000.0 / (earth.radius + 200.0), rel=1e-6)
    assert np.linalg.norm(g) < earth.gravity_at_origin  # higher up, weaker


def test_bad_earth_config():
    with pytest.raises(FusionError, match="latitude"):
        EarthModel(earth_rotation=True)
    with pytest.raises(FusionError, match="latitude"):
        EarthModel(latitude_deg=123.0)
