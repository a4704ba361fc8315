"""Local NED metres <-> latitude/longitude, the one flat-earth model the simulator and the vehicle share.

Theory of operation
-------------------
An equirectangular projection (a local tangent plane) about an origin on a
sphere of radius :data:`EARTH_RADIUS_M` (the IUGG mean Earth radius,
6 371 008.8 m): one radian of latitude is ``R`` metres north, one radian of
longitude is ``R cos(lat0)`` metres east, altitude is minus down. Against the
WGS-84 ellipsoid the scale differs by up to about 0.5 %, and the planar
approximation adds an error of order ``d**2 tan(lat) / R`` (about 0.2 m at
1 km and 45 deg, 16 m at 10 km): right for a survey of a few km, wrong for
navigation beyond that.

Both directions are exact inverses of each other (up to rounding), so a
position the vehicle converts to latitude/longitude for its autopilot comes
back as the same metres in the simulator, which uses the same functions.
Longitude differences are wrapped to [-180, 180) so an origin near the
antimeridian works.
"""

from __future__ import annotations

import math

EARTH_RADIUS_M = 6_371_008.8


def ned_to_geodetic(
    lat0_deg: float, lon0_deg: float, alt0_m: float, north_m: float, east_m: float, down_m: float = 0.0
) -> tuple[float, float, float]:
    """(north, east, down) metres from the origin (lat0, lon0, alt0 AMSL) -> (lat_deg, lon_deg, alt_m AMSL)."""
    lat = lat0_deg + math.degrees(north_m / EARTH_RADIUS_M)
    lon = lon0_deg + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(lat0_deg))))
    return lat, lon, alt0_m - down_m


def geodetic_to_ned(
    lat0_deg: float, lon0_deg: float, alt0_m: float, lat_deg: float, lon_deg: float, alt_m: float = 0.0
) -> tuple[float, float, float]:
    """(lat_deg, lon_deg, alt_m AMSL) -> (north, east, down) metres from the origin; inverse of ned_to_geodetic."""
    north = math.radians(lat_deg - lat0_deg) * EARTH_RADIUS_M
    dlon = (lon_deg - lon0_deg + 180.0) % 360.0 - 180.0
    east = math.radians(dlon) * EARTH_RADIUS_M * math.cos(math.radians(lat0_deg))
    return north, east, alt0_m - alt_m


def origin_of(lat_deg: float, lon_deg: float, north_m: float, east_m: float) -> tuple[float, float]:
    """(lat0, lon0) of the local frame in which a point at (lat, lon) sits at (north, east) metres.

    E.g. an autopilot's HOME_POSITION gives both its geodetic position and its local x/y: this recovers
    the local frame's origin so any local waypoint can be converted to latitude/longitude.
    """
    lat0 = lat_deg - math.degrees(north_m / EARTH_RADIUS_M)
    lon0 = lon_deg - math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
    return lat0, lon0


__all__ = ["EARTH_RADIUS_M", "geodetic_to_ned", "ned_to_geodetic", "origin_of"]
