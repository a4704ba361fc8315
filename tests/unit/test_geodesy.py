"""shared.geodesy against hand-computed cases: a degree of latitude on the mean-radius sphere is 2*pi*R/360."""

import math

import pytest

from corobot.shared.geodesy import EARTH_RADIUS_M, geodetic_to_ned, ned_to_geodetic, origin_of
from corobot.sim.autopilot.kinematics import GeoOrigin

# 2 * pi * 6 371 008.8 m / 360 = 111 195.08 m per degree of latitude (the often quoted 111.195 km);
# at 60 deg latitude a degree of longitude is half that (cos 60 = 1/2): 55 597.54 m.
DEG_LAT_M = 111_195.08
DEG_LON_60_M = 55_597.54


def test_one_degree_of_latitude_and_of_longitude_at_60_deg():
    lat, lon, alt = ned_to_geodetic(0.0, 10.0, 5.0, DEG_LAT_M, 0.0, 2.0)
    assert (lat, lon, alt) == pytest.approx((1.0, 10.0, 3.0), abs=2e-7)  # 1e-7 deg is 1.1 cm
    lat, lon, _ = ned_to_geodetic(60.0, -71.0, 0.0, 0.0, DEG_LON_60_M)
    assert (lat, lon) == pytest.approx((60.0, -70.0), abs=2e-7)
    assert 2 * math.pi * EARTH_RADIUS_M / 360 == pytest.approx(DEG_LAT_M, abs=0.01)


def test_inverse_and_antimeridian_wrap():
    n, e, d = geodetic_to_ned(60.0, 179.9, 0.0, 60.0, -179.9, -4.0)  # 0.2 deg east across the antimeridian
    assert (n, e, d) == pytest.approx((0.0, 0.2 * DEG_LON_60_M, 4.0), abs=0.01)
    for north, east in ((123.4, -56.7), (-1000.0, 2500.0)):
        back = geodetic_to_ned(42.36, -71.09, 3.0, *ned_to_geodetic(42.36, -71.09, 3.0, north, east, 1.5))
        assert back == pytest.approx((north, east, 1.5), abs=1e-6)


def test_origin_of_a_point_known_in_both_frames():
    lat, lon, _ = ned_to_geodetic(42.0, -71.0, 0.0, 30.0, -40.0)
    assert origin_of(lat, lon, 30.0, -40.0) == pytest.approx((42.0, -71.0), abs=1e-9)


def test_the_simulators_origin_uses_the_same_model():
    o = GeoOrigin(lat_deg=60.0, lon_deg=-71.0, alt_m=0.0)
    assert o.ned_to_geodetic(DEG_LAT_M, DEG_LON_60_M, 0.0)[:2] == pytest.approx((61.0, -70.0), abs=1e-3)
