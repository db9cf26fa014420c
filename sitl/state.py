"""The vehicle's kinematic state, read once per tick from the airframe into one immutable value."""

from __future__ import annotations

from dataclasses import dataclass

from sitl.airframe import GEAR_HEIGHT_M

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class VehicleState:
    """Where the vehicle is and how it moves, at the start of a tick (SI, named frames)."""

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    """Altitude of the CG above mean sea level, m."""
    pos_ned: Vec3
    """Gear position in local NED from home, m."""
    vel_ned: Vec3
    att: Vec3
    """(roll, pitch, yaw), rad."""
    rates: Vec3
    """Body rates FRD, rad/s."""
    agl_m: float

    @classmethod
    def read(cls, airframe, origin) -> VehicleState:
        lat, lon, alt = airframe.geodetic()
        return cls(
            lat_deg=lat,
            lon_deg=lon,
            alt_amsl_m=alt,
            pos_ned=origin.to_ned_m(lat, lon, alt - GEAR_HEIGHT_M),
            vel_ned=airframe.vel_ned_mps(),
            att=airframe.attitude_rad(),
            rates=airframe.rates_frd_rps(),
            agl_m=airframe.agl_m(),
        )
