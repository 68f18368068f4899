"""The simulated GPS: world ENU metres <-> WGS-84 around an origin, flat-earth.

Latitude and longitude move by ``north / R`` and ``east / (R cos(lat0))``
radians (R = 6 371 000 m, the spherical-earth radius PX4's map projection
uses near the origin); altitude is the origin's AMSL plus ``up``. Within 1 km
of the origin the error against WGS-84 is far below a real receiver's.
"""

from __future__ import annotations

import math

__all__ = ["EARTH_RADIUS_M", "enu_to_geodetic"]

EARTH_RADIUS_M = 6_371_000.0


def enu_to_geodetic(east_m: float, north_m: float, up_m: float,
                    origin_lat_deg: float, origin_lon_deg: float, origin_alt_m: float) -> tuple[float, float, float]:
    """(latitude deg, longitude deg, altitude m AMSL) of the ENU point (m) from the origin."""
    lat = origin_lat_deg + math.degrees(north_m / EARTH_RADIUS_M)
    lon = origin_lon_deg + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(origin_lat_deg))))
    return lat, lon, origin_alt_m + up_m
