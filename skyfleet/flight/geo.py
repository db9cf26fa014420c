"""Geodetic ↔ local ENU on the WGS-84 tangent plane at an origin (the scenario area's corner).

The same first-order formulas as the vehicles' side (`sitl/geo.py`) and `skyfleet sitl`'s
placement: north and east scale with the meridian and prime-vertical radii of curvature at the
origin's latitude, up is the altitude difference. Exact inverses of each other; good to
centimetres over the few kilometres of a scenario area. Altitudes are metres AMSL (the
vehicles report AMSL = height above the WGS-84 ellipsoid, as their SITL peers do).
"""

from __future__ import annotations

import math

WGS84_A_M = 6378137.0
"""WGS-84 semi-major axis, metres."""
WGS84_F = 1.0 / 298.257223563
"""WGS-84 flattening."""
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
"""WGS-84 first eccentricity squared."""


def tangent_radii_m(lat0_deg: float) -> tuple[float, float]:
    """(metres per radian of latitude, metres per radian of longitude) at ``lat0_deg``."""
    lat0 = math.radians(lat0_deg)
    s2 = math.sin(lat0) ** 2
    r_north_m = WGS84_A_M * (1 - WGS84_E2) / (1 - WGS84_E2 * s2) ** 1.5
    r_east_m = WGS84_A_M / math.sqrt(1 - WGS84_E2 * s2) * math.cos(lat0)
    return r_north_m, r_east_m


def enu_to_geodetic(
    east_m: float, north_m: float, up_m: float, lat0_deg: float, lon0_deg: float, alt0_m: float
) -> tuple[float, float, float]:
    """ENU metres from a geodetic origin → (lat_deg, lon_deg, alt_m)."""
    r_north_m, r_east_m = tangent_radii_m(lat0_deg)
    return (
        lat0_deg + math.degrees(north_m / r_north_m),
        lon0_deg + math.degrees(east_m / r_east_m),
        alt0_m + up_m,
    )


def geodetic_to_enu(
    lat_deg: float, lon_deg: float, alt_m: float, lat0_deg: float, lon0_deg: float, alt0_m: float
) -> tuple[float, float, float]:
    """(lat_deg, lon_deg, alt_m) → ENU metres (east, north, up) from a geodetic origin."""
    r_north_m, r_east_m = tangent_radii_m(lat0_deg)
    return (
        math.radians(lon_deg - lon0_deg) * r_east_m,
        math.radians(lat_deg - lat0_deg) * r_north_m,
        alt_m - alt0_m,
    )


__all__ = ["WGS84_A_M", "WGS84_E2", "enu_to_geodetic", "geodetic_to_enu", "tangent_radii_m"]
