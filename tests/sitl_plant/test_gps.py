"""The simulated GPS's flat-earth projection, checked against the sphere's arc lengths."""

import math

import pytest

from sitl_plant.gps import EARTH_RADIUS_M, enu_to_geodetic


def test_origin_maps_to_itself():
    assert enu_to_geodetic(0.0, 0.0, 0.0, 47.4, 8.5, 488.0) == (47.4, 8.5, 488.0)


def test_a_metre_north_is_one_arc_metre_of_latitude_and_up_is_altitude():
    lat, lon, alt = enu_to_geodetic(0.0, 1.0, 2.5, 47.4, 8.5, 488.0)
    assert math.radians(lat - 47.4) * EARTH_RADIUS_M == pytest.approx(1.0, rel=1e-9)
    assert lon == 8.5 and alt == 490.5


def test_a_metre_east_spans_more_longitude_where_meridians_converge():
    _, lon_equator, _ = enu_to_geodetic(1.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    _, lon_60, _ = enu_to_geodetic(1.0, 0.0, 0.0, 60.0, 0.0, 0.0)
    assert lon_60 == pytest.approx(2.0 * lon_equator, rel=1e-12)  # cos 60 deg = 1/2
