"""PX4's flight rules on the shared guidance (`Px4Flight`): OFFBOARD only while an offboard
setpoint stream is present, setpoints kept (not followed) outside OFFBOARD, the offboard-loss
failsafe (COM_OF_LOSS_T, COM_OBL_RC_ACT), takeoff as AUTO.TAKEOFF then AUTO.LOITER, and PX4's
mode names in STATUSTEXTs. Mode numbers on the wire are `sitl.mavlink.autopilots.PX4`; physics,
controller and guidance are `Flight`'s, unchanged.

The neutral modes behind PX4's: OFFBOARD = GUIDED (velocity / position setpoints), AUTO.LOITER =
LOITER (hold), AUTO.RTL = RTL, AUTO.LAND = LAND, and AUTO.TAKEOFF = LOITER while the guidance
is still climbing (it holds when the climb ends, which is AUTO.LOITER)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from sitl.flight import ACCEPTED, DENIED, FAILED, INFO, Flight
from sitl.mavlink.autopilots import PX4
from sitl.modes import Limits, Mode, Now, Sub, brake_hold, hold_here
from sitl.state import Vec3

TEMPORARILY_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
LOSS_ACTIONS = {3: Mode.RTL, 4: Mode.LAND, 5: Mode.LOITER}
"""COM_OBL_RC_ACT → mode: 3 Return, 4 Land, 5 Hold (PX4's other choices need a pilot)."""


@dataclass(frozen=True)
class OffboardSetpoint:
    """The latest setpoint received, followed or not (resolved to NED when it came)."""

    pos: Vec3 | None
    vel: Vec3
    yaw: float | None
    rate: float | None
    now: Now


class Px4Flight(Flight):
    """`Flight` with PX4's mode rules; the vehicle picks it for `--autopilot px4`."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.mode = Mode.LOITER  # PX4 without a pilot starts in Hold, not OFFBOARD
        self.setpoint: OffboardSetpoint | None = None
        self.now = Now(0.0, -math.inf)
        """The latest tick's (or setpoint's) times: mode switches check the stream at these."""

    def mode_name(self, mode: Mode) -> str:
        return PX4.name(mode)

    def limits(self) -> Limits:
        # no setpoint timeout inside OFFBOARD's guidance: losing the stream leaves OFFBOARD
        p = self.params
        return Limits.from_params(
            p, self.cfg.v_max_mps, timeout_param=None, v_xy_mps=p["MPC_XY_VEL_MAX"]
        )

    def offboard_signal(self, now: Now) -> bool:
        """A setpoint arrived within COM_OF_LOSS_T (on either clock), as PX4's offboard check."""
        sp = self.setpoint
        if sp is None:
            return False
        timeout = self.params["COM_OF_LOSS_T"]
        return now.sim_s - sp.now.sim_s <= timeout or now.wall_s - sp.now.wall_s <= timeout

    # --- commands ------------------------------------------------------------------------
    def set_mode(self, mode: Mode) -> tuple[int, str]:
        if mode == Mode.GUIDED and self.mode != Mode.GUIDED:
            if not self.offboard_signal(self.now):
                return TEMPORARILY_REJECTED, "Switching to Offboard is currently not available"
        if mode == Mode.LOITER and self.guid.kind == Sub.TAKEOFF and not self.landed:
            self.guid = hold_here(self.guid, self.state)  # Hold stops a takeoff where it is
            self.out.text(INFO, f"Mode {self.mode_name(mode)}")
            return ACCEPTED, ""
        result = super().set_mode(mode)
        if mode == Mode.GUIDED and result[0] == ACCEPTED and self.setpoint is not None:
            sp = self.setpoint  # OFFBOARD flies the latest setpoint at once
            super().follow(sp.pos, sp.vel, sp.yaw, sp.rate, sp.now)
        return result

    def takeoff(self, alt_rel_m: float) -> tuple[int, str]:
        """PX4's NAV_TAKEOFF: from any mode while armed on the ground; no altitude (NaN) or one
        below MIS_TAKEOFF_ALT means MIS_TAKEOFF_ALT. Reported as AUTO.TAKEOFF, then AUTO.LOITER."""
        if alt_rel_m > self.params["FENCE_ALT_MAX"]:
            return DENIED, f"Takeoff altitude {alt_rel_m:g} m out of range"
        if not self.armed:
            return FAILED, "Takeoff: not armed"
        if not self.landed:
            return FAILED, "Takeoff: already flying"
        lowest = self.params["MIS_TAKEOFF_ALT"]
        if not alt_rel_m >= lowest:  # NaN included
            self.out.text(INFO, f"Using minimum takeoff altitude: {lowest:.2f} m")
            alt_rel_m = lowest
        self.mode = Mode.LOITER
        return self.climb_to(alt_rel_m)

    def follow(self, pos: Vec3 | None, vel: Vec3, yaw: float | None, rate: float | None, now: Now):
        """Every setpoint keeps the offboard signal alive; only OFFBOARD flies it."""
        self.setpoint = OffboardSetpoint(pos, vel, yaw, rate, now)
        self.now = now
        super().follow(pos, vel, yaw, rate, now)

    # --- one tick --------------------------------------------------------------------------
    def failsafes(self, now: Now) -> None:
        self.now = now
        super().failsafes(now)
        if self.mode == Mode.GUIDED and not self.offboard_signal(now):
            self._offboard_lost()

    def _offboard_lost(self) -> None:
        """COM_OBL_RC_ACT when flying; Hold (AUTO.LOITER) on the ground."""
        flying = self.armed and not self.landed
        action = LOSS_ACTIONS[int(self.params["COM_OBL_RC_ACT"])] if flying else Mode.LOITER
        self.out.text(
            mavlink.MAV_SEVERITY_CRITICAL, f"Failsafe: no offboard signal, {self.mode_name(action)}"
        )
        self.set_mode(action)
        if flying and action == Mode.LOITER:  # hold where the vehicle stops, not where it was
            self.guid = brake_hold(self.guid, self.state, self.limits().accel)
