"""Local NED <-> latitude/longitude around home, as PX4's MapProjection (azimuthal
equidistant, spherical Earth)."""
from __future__ import annotations

import math

EARTH_RADIUS_M = 6371000.0  # PX4 CONSTANTS_RADIUS_OF_EARTH


def local_to_global(north_m: float, east_m: float, lat0_deg: float, lon0_deg: float):
    """Azimuthal equidistant reprojection around home, as PX4's MapProjection."""
    lat0, lon0 = math.radians(lat0_deg), math.radians(lon0_deg)
    xr, yr = north_m / EARTH_RADIUS_M, east_m / EARTH_RADIUS_M
    c = math.hypot(xr, yr)
    if c < 1e-12:
        return lat0_deg, lon0_deg
    sc, cc = math.sin(c), math.cos(c)
    lat = math.asin(cc * math.sin(lat0) + xr * sc * math.cos(lat0) / c)
    lon = lon0 + math.atan2(yr * sc, c * math.cos(lat0) * cc - xr * math.sin(lat0) * sc)
    return math.degrees(lat), math.degrees(lon)


def global_to_local(lat_deg: float, lon_deg: float, lat0_deg: float, lon0_deg: float):
    lat0, lon0 = math.radians(lat0_deg), math.radians(lon0_deg)
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    cdl = math.cos(lon - lon0)
    arg = max(-1.0, min(1.0, math.sin(lat0) * math.sin(lat) + math.cos(lat0) * math.cos(lat) * cdl))
    c = math.acos(arg)
    k = 1.0 if abs(c) < 1e-12 else c / math.sin(c)
    north = k * (math.cos(lat0) * math.sin(lat) - math.sin(lat0) * math.cos(lat) * cdl) * EARTH_RADIUS_M
    east = k * math.cos(lat) * math.sin(lon - lon0) * EARTH_RADIUS_M
    return north, east
