"""Flight: kinematic fleet (Ruckig-smoothed, v_max, d_min), propulsion power, separation."""

from skyfleet.flight.kinematics import KinematicFleet
from skyfleet.flight.propulsion import propulsion_energy_j, propulsion_power_w
from skyfleet.flight.separation import enforce_separation, min_separation_m, place_initial
from skyfleet.flight.smoothing import RuckigError, RuckigSmoother

__all__ = [
    "KinematicFleet",
    "RuckigError",
    "RuckigSmoother",
    "enforce_separation",
    "min_separation_m",
    "place_initial",
    "propulsion_energy_j",
    "propulsion_power_w",
]
