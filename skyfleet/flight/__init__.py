"""Flight: kinematic fleet (Ruckig-smoothed, v_max, d_min), propulsion power, separation, and
the vehicle link (MavlinkFleet over MAVLink 2, the lockstep clock driver, ENU ↔ geodetic)."""

from typing import TYPE_CHECKING, Any

from skyfleet.flight.geo import enu_to_geodetic, geodetic_to_enu
from skyfleet.flight.kinematics import KinematicFleet
from skyfleet.flight.lockstep import LockstepDriver
from skyfleet.flight.propulsion import propulsion_energy_j, propulsion_power_w
from skyfleet.flight.separation import enforce_separation, min_separation_m, place_initial
from skyfleet.flight.smoothing import RuckigError, RuckigSmoother

if TYPE_CHECKING:
    from skyfleet.flight.mavlink_fleet import (
        FleetError,
        MavlinkFleet,
        SetpointShaper,
        TelemetryState,
        separation_limit,
    )

_LINK = {"FleetError", "MavlinkFleet", "SetpointShaper", "TelemetryState", "separation_limit"}


def __getattr__(name: str) -> Any:
    # The vehicle link loads pymavlink: only on first use, not for every fast-path import.
    if name in _LINK:
        from skyfleet.flight import mavlink_fleet

        return getattr(mavlink_fleet, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "FleetError",
    "KinematicFleet",
    "LockstepDriver",
    "MavlinkFleet",
    "RuckigError",
    "RuckigSmoother",
    "SetpointShaper",
    "TelemetryState",
    "enforce_separation",
    "enu_to_geodetic",
    "geodetic_to_enu",
    "min_separation_m",
    "place_initial",
    "propulsion_energy_j",
    "propulsion_power_w",
    "separation_limit",
]
