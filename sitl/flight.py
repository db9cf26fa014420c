"""The flight state machine: mode, arming, takeoff, setpoints taken over, and each tick's
failsafes and guidance step. Pure logic: fed a `VehicleState` and times, it changes its own
state, resets the controller, and puts its STATUSTEXTs in an `Outbox`."""

from __future__ import annotations

import math
from dataclasses import replace

from pymavlink.dialects.v20 import common as mavlink

from sitl.failsafe import (
    FenceLimiter,
    GcsWatchdog,
    TouchdownDetector,
    auto_disarm_due,
    resting_on_ground,
)
from sitl.modes import (
    ARMABLE_MODES,
    FLYABLE_MODES,
    GUIDANCE,
    MODE_ENTRY,
    Guidance,
    Limits,
    Mode,
    Now,
    Sub,
    hold_here,
)
from sitl.outbox import Outbox
from sitl.state import Vec3, VehicleState

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
FAILED = mavlink.MAV_RESULT_FAILED
DENIED = mavlink.MAV_RESULT_DENIED
INFO = mavlink.MAV_SEVERITY_INFO


class Flight:
    """Armed, landed, mode and guidance of one vehicle, and the rules between them."""

    def __init__(self, cfg, params, ctl, origin, out: Outbox, state: VehicleState) -> None:
        self.cfg = cfg
        self.params = params
        self.ctl = ctl
        self.out = out
        self.state = state
        """The latest state read from the airframe (set by the tick loop)."""
        self.armed = cfg.spawn_agl_m > 0.0
        self.landed = cfg.spawn_agl_m <= 0.0
        self.mode = Mode.LOITER if self.armed else Mode.GUIDED
        self.guid = Guidance()
        self.armed_on_ground_s = 0.0
        self.ready_at_s = 0.0 if self.armed else cfg.ready_after_s
        """When home is set and the fix good (sim s): arming is refused before."""
        self.fence = FenceLimiter(cfg.fence, origin)
        self.gcs = GcsWatchdog()
        self.touchdown = TouchdownDetector()
        if self.armed:
            self.guid = hold_here(self.guid, state)

    @property
    def motors_on(self) -> bool:
        return self.armed and self.guid.kind != Sub.IDLE

    def mode_name(self, mode: Mode) -> str:
        """The mode's name in STATUSTEXTs (an autopilot's rules may name it its own way)."""
        return mode.name

    def limits(self) -> Limits:
        """This tick's speeds, accelerations and setpoint timeout."""
        return Limits.from_params(self.params, self.cfg.v_max_mps)

    # --- commands ------------------------------------------------------------------------
    def set_mode(self, mode: Mode) -> tuple[int, str]:
        """Switch mode; returns (MAV_RESULT, reason)."""
        if mode not in FLYABLE_MODES:
            return DENIED, f"{self.mode_name(mode)} needs a pilot; not supported"
        if mode == self.mode:
            return ACCEPTED, ""
        self.mode = mode
        self.gcs.active = False
        if not self.armed or self.landed:
            self.guid = replace(self.guid, kind=Sub.IDLE)
        else:
            self.guid = MODE_ENTRY[mode](self.guid, self.state)
        self.out.text(INFO, f"Mode {self.mode_name(mode)}")
        return ACCEPTED, ""

    def arm(self, arm: bool, force: bool, sim_s: float) -> tuple[int, str]:
        if not arm:
            if not self.armed:
                return ACCEPTED, ""
            if not self.landed and not force:
                return FAILED, "Disarm refused: flying"
            self.disarm("Disarming motors")
            return ACCEPTED, ""
        if self.armed:
            return ACCEPTED, ""
        if not force and self.params["ARMING_CHECK"]:
            if not self.ready(sim_s):
                return FAILED, "Arm: AHRS: waiting for home"
            if self.mode not in ARMABLE_MODES:
                return FAILED, f"PreArm: Mode {self.mode_name(self.mode)} not armable"
            if not self.landed:
                return FAILED, "PreArm: not landed"
        self.armed = True
        self.armed_on_ground_s = sim_s
        self.guid = replace(self.guid, kind=Sub.IDLE)
        self.ctl.reset()
        self.out.text(INFO, "Arming motors")
        return ACCEPTED, ""

    def ready(self, sim_s: float) -> bool:
        """Home set and a 3D fix: what a stock autopilot waits for after boot."""
        return sim_s + 1e-9 >= self.ready_at_s

    def disarm(self, why: str) -> None:
        self.armed = False
        self.guid = replace(self.guid, kind=Sub.IDLE)
        self.ctl.reset()
        self.out.text(INFO, why)

    def takeoff(self, alt_rel_m: float) -> tuple[int, str]:
        if not math.isfinite(alt_rel_m) or not (1.0 <= alt_rel_m <= self.params["FENCE_ALT_MAX"]):
            return DENIED, f"Takeoff altitude {alt_rel_m:g} m out of range"
        if self.mode != Mode.GUIDED:
            return FAILED, "Takeoff needs GUIDED"
        if not self.armed:
            return FAILED, "Takeoff: not armed"
        if not self.landed:
            # as ArduCopter (Mode::do_user_takeoff): no second takeoff while flying
            return FAILED, "Takeoff: already flying"
        return self.climb_to(alt_rel_m)

    def climb_to(self, alt_rel_m: float) -> tuple[int, str]:
        """Start a checked takeoff: climb straight up to `alt_rel_m` above home."""
        n, e, _ = self.state.pos_ned
        self.guid = replace(
            self.guid, kind=Sub.TAKEOFF, target_ned_m=(n, e, -alt_rel_m), yaw_rad=self.state.att[2]
        )
        self.ctl.reset()
        self.out.text(INFO, f"Takeoff to {alt_rel_m:.1f} m")
        return ACCEPTED, ""

    def follow(self, pos: Vec3 | None, vel: Vec3, yaw: float | None, rate: float | None, now: Now):
        """A decoded setpoint (NED, resolved): only for a flying vehicle in GUIDED, as
        ArduCopter; once airborne it takes over a takeoff in progress."""
        if self.mode != Mode.GUIDED or not self.armed or self.landed:
            return
        g = self.guid
        if pos is not None:
            g = replace(g, kind=Sub.POSITION, target_ned_m=pos)
        else:
            if g.kind != Sub.VELOCITY:
                g = replace(g, target_ned_m=self.state.pos_ned)
            g = replace(g, kind=Sub.VELOCITY, vel_ned_mps=vel)
        if yaw is not None:
            yaw_sp = yaw
        elif rate is not None:
            yaw_sp = None
        else:
            yaw_sp = g.yaw_rad if g.yaw_rad is not None else self.state.att[2]
        self.guid = replace(
            g,
            yaw_rad=yaw_sp,
            yaw_rate_rps=rate if rate is not None else 0.0,
            last_setpoint_sim_s=now.sim_s,
            last_setpoint_wall_s=now.wall_s,
            timed_out=False,
        )

    # --- one tick --------------------------------------------------------------------------
    def failsafes(self, now: Now) -> None:
        s = self.state
        if not self.armed:
            self.landed = resting_on_ground(s)
            return
        if self.landed and s.agl_m > 0.3:
            self.landed = False
        action = self.gcs.check(self.params, self.landed, self.mode, now.sim_s, now.wall_s)
        if action is not None:
            self.set_mode(action)
            self.gcs.active = True
            self.out.text(mavlink.MAV_SEVERITY_CRITICAL, f"GCS Failsafe: {self.mode_name(action)}")

    def guidance(self, now: Now) -> tuple[Vec3, float | None, float]:
        """This tick's (velocity NED, yaw or None, yaw rate) setpoint."""
        p, s, v_max = self.params, self.state, self.cfg.v_max_mps
        lim = self.limits()
        self.ctl.angle_max_rad = math.radians(p["ANGLE_MAX"] / 100.0)
        kind = self.guid.kind
        step = GUIDANCE[kind].step(self.guid, s, lim, now)
        self.guid = step.guid
        if step.text is not None:
            self.out.text(*step.text)
        if kind == Sub.IDLE:
            if (
                self.armed
                and self.landed
                and auto_disarm_due(p["DISARM_DELAY"], self.armed_on_ground_s, now.sim_s)
            ):
                self.disarm("Auto-disarm: landed")
            return step.vel, None, 0.0
        if kind == Sub.LAND and self.touchdown.update(s, now.sim_s):
            self.landed = True
            self.disarm("Land complete, disarming")
        vel, report = self.fence.limit(step.vel, s.pos_ned, lim.accel, p)
        if report:
            self.out.text(mavlink.MAV_SEVERITY_WARNING, "Fence: holding at the edge")
        sp = math.hypot(vel[0], vel[1])
        if sp > v_max:  # v_max bounds every mode's horizontal speed
            vel = (vel[0] * v_max / sp, vel[1] * v_max / sp, vel[2])
        return vel, self.guid.yaw_rad, self.guid.yaw_rate_rps
