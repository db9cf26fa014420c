"""Failsafes and landing detection: the fence limiter, the GCS-link watchdog, touchdown and
auto-disarm. Each is a small state machine fed this tick's state and times; none sends anything
(callers turn their results into mode changes and STATUSTEXTs)."""

from __future__ import annotations

import math

from sitl.modes import Mode
from sitl.state import Vec3, VehicleState


class FenceLimiter:
    """Scale down velocity that would carry the vehicle through the fence: stop at the edge."""

    def __init__(self, fence, origin) -> None:
        self.box: tuple[float, float, float, float] | None = None
        """(north0, east0, size_north, size_east) of the area in local NED, or None."""
        if fence is not None:
            n0, e0, _ = origin.to_ned_m(fence.corner_lat_deg, fence.corner_lon_deg, origin.alt_m)
            self.box = (n0, e0, fence.size_north_m, fence.size_east_m)
        self.breached = False
        self.reported = False

    def limit(self, vel: Vec3, pos: Vec3, accel: float, params) -> tuple[Vec3, bool]:
        """(limited velocity, whether a new breach is to be reported)."""
        self.breached = False
        if not params["FENCE_ENABLE"]:
            return vel, False
        margin = params["FENCE_MARGIN"]
        vn, ve, vd = vel
        n, e, d = pos
        if self.box is not None:
            n0, e0, size_n, size_e = self.box
            vn, b1 = axis_limit(n, vn, n0 + margin, n0 + size_n - margin, accel)
            ve, b2 = axis_limit(e, ve, e0 + margin, e0 + size_e - margin, accel)
            self.breached = b1 or b2
        up, b3 = axis_limit(-d, -vd, -1e9, params["FENCE_ALT_MAX"] - margin, accel)
        vd = -up
        if b3:
            self.breached = True
        report = self.breached and not self.reported
        self.reported = self.breached
        return (vn, ve, vd), report


class GcsWatchdog:
    """GCS-lost failsafe: silent on both clocks for FS_GCS_TIMEOUT while flying → RTL or LAND."""

    def __init__(self) -> None:
        self.last_sim_s: float | None = None
        self.last_wall_s = 0.0
        self.active = False
        """In a GCS failsafe (cleared by the next mode change)."""

    def heard(self, sim_s: float, wall_s: float) -> None:
        self.last_sim_s = sim_s
        self.last_wall_s = wall_s

    def check(self, params, landed: bool, mode: Mode, sim_s: float, wall_s: float) -> Mode | None:
        """The failsafe's mode if it fires now, else None."""
        if (
            self.last_sim_s is None
            or not params["FS_GCS_ENABLE"]
            or landed
            or self.active
            or mode in (Mode.RTL, Mode.LAND)
        ):
            return None
        timeout = params["FS_GCS_TIMEOUT"]
        if sim_s - self.last_sim_s > timeout and wall_s - self.last_wall_s > timeout:
            return Mode.LAND if params["FS_GCS_ENABLE"] == 5 else Mode.RTL
        return None


class TouchdownDetector:
    """Landed once on the ground and nearly still for 0.5 s (while landing)."""

    def __init__(self) -> None:
        self.since_s = 0.0

    def update(self, s: VehicleState, sim_s: float) -> bool:
        if s.agl_m < 0.15 and abs(s.vel_ned[2]) < 0.3:
            if self.since_s == 0.0:
                self.since_s = sim_s
            elif sim_s - self.since_s > 0.5:
                self.since_s = 0.0
                return True
        else:
            self.since_s = 0.0
        return False


def resting_on_ground(s: VehicleState) -> bool:
    """Unpowered: landed once resting on the ground (after a forced disarm, say)."""
    return s.agl_m < 0.2 and abs(s.vel_ned[2]) < 0.3


def auto_disarm_due(delay_s: float, armed_on_ground_s: float, sim_s: float) -> bool:
    """DISARM_DELAY: armed on the ground this long without taking off (0: never)."""
    return delay_s > 0 and sim_s - armed_on_ground_s > delay_s


def axis_limit(x: float, v: float, lo: float, hi: float, accel: float) -> tuple[float, bool]:
    """Limit velocity `v` on an axis so the vehicle can stop inside [lo, hi]; push back if out."""
    breached = False
    if x >= hi:
        v = min(v, -0.5 * (x - hi))
        breached = v >= 0 or x > hi + 0.5
        breached = True if x > hi else breached
    elif v > 0:
        vmax = math.sqrt(2.0 * accel * (hi - x))
        if v > vmax:
            v, breached = vmax, (hi - x) < 1.0
    if x <= lo:
        v = max(v, 0.5 * (lo - x))
        breached = True if x < lo else breached
    elif v < 0:
        vmax = math.sqrt(2.0 * accel * (x - lo))
        if -v > vmax:
            v, breached = -vmax, breached or (x - lo) < 1.0
    return v, breached
