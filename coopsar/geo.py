"""Local world ENU <-> geodetic (WGS-84 latitude, longitude, altitude AMSL) around an origin.

Indoors there is no GNSS, but MAVLink ground stations (QGroundControl's map, MAVSDK's
telemetry) want GLOBAL_POSITION_INT and HOME_POSITION in degrees. PX4 answers that from its
EKF's local origin (set by SET_GPS_GLOBAL_ORIGIN when flying on vision): it maps the local
NED frame to the sphere with an azimuthal equidistant projection about that origin
(``MapProjection`` in PX4's ``src/lib/geo/geo.cpp``, Earth radius 6 371 000 m). This module
is the same projection, with the world ENU frame's (0, 0, 0) at the origin and world z
added to the origin's altitude.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

EARTH_RADIUS_M = 6371000.0  # PX4's CONSTANTS_RADIUS_OF_EARTH


@dataclass(frozen=True)
class Geodetic:
    """A geodetic point: degrees and metres above mean sea level."""

    lat: float
    lon: float
    alt: float


def enu_to_geodetic(origin: Geodetic, east: float, north: float, up: float) -> Geodetic:
    """The geodetic point of world ENU ``(east, north, up)`` metres from ``origin``."""
    ref_lat, ref_lon = math.radians(origin.lat), math.radians(origin.lon)
    x, y = north / EARTH_RADIUS_M, east / EARTH_RADIUS_M
    c = math.hypot(x, y)
    if c < 1e-12:
        lat, lon = ref_lat, ref_lon
    else:
        sin_c, cos_c = math.sin(c), math.cos(c)
        lat = math.asin(cos_c * math.sin(ref_lat) + x * sin_c * math.cos(ref_lat) / c)
        lon = ref_lon + math.atan2(y * sin_c, c * math.cos(ref_lat) * cos_c - x * math.sin(ref_lat) * sin_c)
    return Geodetic(math.degrees(lat), _wrap_deg(math.degrees(lon)), origin.alt + up)


def geodetic_to_enu(origin: Geodetic, point: Geodetic) -> tuple[float, float, float]:
    """World ENU ``(east, north, up)`` metres of ``point`` relative to ``origin``."""
    ref_lat, ref_lon = math.radians(origin.lat), math.radians(origin.lon)
    lat, lon = math.radians(point.lat), math.radians(point.lon)
    cos_d_lon = math.cos(lon - ref_lon)
    arg = max(-1.0, min(1.0, math.sin(ref_lat) * math.sin(lat) + math.cos(ref_lat) * math.cos(lat) * cos_d_lon))
    c = math.acos(arg)
    k = 1.0 if abs(c) < 1e-12 else c / math.sin(c)
    north = k * (math.cos(ref_lat) * math.sin(lat) - math.sin(ref_lat) * math.cos(lat) * cos_d_lon) * EARTH_RADIUS_M
    east = k * math.cos(lat) * math.sin(lon - ref_lon) * EARTH_RADIUS_M
    return east, north, point.alt - origin.alt


def _wrap_deg(a: float) -> float:
    return a if -180.0 <= a <= 180.0 else (a + 180.0) % 360.0 - 180.0
