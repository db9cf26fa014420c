"""Geodetic ↔ local NED on the WGS-84 ellipsoid (tangent plane at an origin).

Good to centimetres over the few kilometres of a scenario area; `alt_m` is height above the
WGS-84 ellipsoid as JSBSim reports it (sitl treats it as AMSL, as its SITL peers do).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

WGS84_A_M = 6378137.0
"""WGS-84 semi-major axis, metres."""
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)


@dataclass(frozen=True)
class GeoOrigin:
    """Tangent-plane origin: NED (0, 0, 0) is at (lat_deg, lon_deg, alt_m)."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    def __post_init__(self) -> None:
        if not (-90.0 < self.lat_deg < 90.0) or not (-180.0 <= self.lon_deg <= 180.0):
            raise ValueError(
                f"origin lat/lon ({self.lat_deg}, {self.lon_deg}) outside (-90..90, -180..180) deg"
            )
        lat = math.radians(self.lat_deg)
        s2 = math.sin(lat) ** 2
        # Meridian and prime-vertical radii of curvature at the origin.
        object.__setattr__(
            self, "_r_north_m", WGS84_A_M * (1 - WGS84_E2) / (1 - WGS84_E2 * s2) ** 1.5
        )
        object.__setattr__(
            self, "_r_east_m", WGS84_A_M / math.sqrt(1 - WGS84_E2 * s2) * math.cos(lat)
        )

    def to_ned_m(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        """Geodetic → (north, east, down) metres from the origin."""
        north_m = math.radians(lat_deg - self.lat_deg) * self._r_north_m  # type: ignore[attr-defined]
        east_m = math.radians(lon_deg - self.lon_deg) * self._r_east_m  # type: ignore[attr-defined]
        return north_m, east_m, self.alt_m - alt_m

    def to_geodetic(
        self, north_m: float, east_m: float, down_m: float
    ) -> tuple[float, float, float]:
        """(north, east, down) metres from the origin → (lat_deg, lon_deg, alt_m)."""
        lat_deg = self.lat_deg + math.degrees(north_m / self._r_north_m)  # type: ignore[attr-defined]
        lon_deg = self.lon_deg + math.degrees(east_m / self._r_east_m)  # type: ignore[attr-defined]
        return lat_deg, lon_deg, self.alt_m - down_m
