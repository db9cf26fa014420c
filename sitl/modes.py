"""Flight modes and guidance: the mode enum, the guidance sub-modes (as ArduCopter's
`mode_guided.cpp` SubMode) and one guidance class per sub-mode. Each `step(g, s, lim, now)` is
pure: guidance state + this tick's vehicle state + limits → velocity setpoint and next state."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import Enum, StrEnum

from pymavlink.dialects.v20 import common as mavlink

from sitl.config import TICK_HZ
from sitl.state import Vec3, VehicleState


class Mode(Enum):
    """Flight modes, autopilot-neutral; `sitl.mavlink.autopilots` encodes them on the wire."""

    STABILIZE = "STABILIZE"
    ALT_HOLD = "ALT_HOLD"
    AUTO = "AUTO"
    GUIDED = "GUIDED"
    LOITER = "LOITER"
    RTL = "RTL"
    LAND = "LAND"
    BRAKE = "BRAKE"


FLYABLE_MODES = {Mode.GUIDED, Mode.LOITER, Mode.RTL, Mode.LAND, Mode.BRAKE}
"""Modes this vehicle can fly without a pilot's sticks (others are refused)."""
ARMABLE_MODES = {Mode.GUIDED, Mode.LOITER}
"""Modes that allow arming (ArduCopter refuses arming in RTL, LAND, BRAKE, AUTO)."""


class Sub(StrEnum):
    """What the vehicle is doing inside its mode."""

    IDLE = "idle"
    TAKEOFF = "takeoff"
    HOLD = "hold"
    VELOCITY = "velocity"
    POSITION = "position"
    RTL_CLIMB = "rtl_climb"
    RTL_RETURN = "rtl_return"
    LAND = "land"


@dataclass(frozen=True)
class Guidance:
    """The guidance state: sub-mode, its targets and the last setpoint's times."""

    kind: Sub = Sub.IDLE
    target_ned_m: Vec3 = (0.0, 0.0, 0.0)
    vel_ned_mps: Vec3 = (0.0, 0.0, 0.0)
    yaw_rad: float | None = None
    yaw_rate_rps: float = 0.0
    last_setpoint_sim_s: float = 0.0
    last_setpoint_wall_s: float = 0.0
    timed_out: bool = False


@dataclass(frozen=True)
class Limits:
    """This tick's speeds and accelerations (SI), from the parameters and v_max."""

    v_xy: float
    v_up: float
    v_dn: float
    accel: float
    land_speed: float
    rtl_alt_m: float
    guid_timeout_s: float

    @classmethod
    def from_params(
        cls,
        p,
        v_max_mps: float,
        timeout_param: str | None = "GUID_TIMEOUT",
        v_xy_mps: float | None = None,
    ) -> Limits:
        """`timeout_param` None: no velocity-setpoint timeout in guidance (PX4's offboard loss
        is a failsafe instead). `v_xy_mps`: the horizontal speed limit of position targets and
        guided velocities (default ArduCopter's WPNAV_SPEED), never above v_max."""
        v_xy = p["WPNAV_SPEED"] / 100.0 if v_xy_mps is None else v_xy_mps
        return cls(
            v_xy=min(v_xy, v_max_mps),
            v_up=p["WPNAV_SPEED_UP"] / 100.0,
            v_dn=p["WPNAV_SPEED_DN"] / 100.0,
            accel=p["WPNAV_ACCEL"] / 100.0,
            land_speed=p["LAND_SPEED"] / 100.0,
            rtl_alt_m=p["RTL_ALT"] / 100.0,
            guid_timeout_s=p[timeout_param] if timeout_param else math.inf,
        )


@dataclass(frozen=True)
class Now:
    sim_s: float
    wall_s: float


@dataclass(frozen=True)
class Step:
    """A guidance step's result: velocity setpoint, next guidance state, a STATUSTEXT or None."""

    vel: Vec3
    guid: Guidance
    text: tuple[int, str] | None = None


# --- guidance state changes ---------------------------------------------------------------
def hold_here(g: Guidance, s: VehicleState) -> Guidance:
    return replace(g, kind=Sub.HOLD, target_ned_m=s.pos_ned, yaw_rad=s.att[2], yaw_rate_rps=0.0)


def brake_hold(g: Guidance, s: VehicleState, accel: float) -> Guidance:
    """Hold where the vehicle will stop, not where it is (no overshoot-and-return)."""
    vn, ve, _ = s.vel_ned
    n, e, d = s.pos_ned
    target = (n + vn * abs(vn) / (2 * accel), e + ve * abs(ve) / (2 * accel), d)
    return replace(g, kind=Sub.HOLD, target_ned_m=target, yaw_rad=s.att[2], yaw_rate_rps=0.0)


def _enter_rtl(g: Guidance, s: VehicleState) -> Guidance:
    return replace(g, kind=Sub.RTL_CLIMB, yaw_rad=s.att[2])


def _enter_land(g: Guidance, s: VehicleState) -> Guidance:
    return replace(g, kind=Sub.LAND, target_ned_m=s.pos_ned, yaw_rad=s.att[2])


MODE_ENTRY = {
    Mode.GUIDED: hold_here,
    Mode.LOITER: hold_here,
    Mode.BRAKE: hold_here,
    Mode.RTL: _enter_rtl,
    Mode.LAND: _enter_land,
}
"""Guidance on entering a flyable mode while armed and flying."""


# --- one guidance class per sub-mode -------------------------------------------------------
class Idle:
    @staticmethod
    def step(g: Guidance, s: VehicleState, lim: Limits, now: Now) -> Step:
        return Step((0.0, 0.0, 0.0), g)


class Hold:
    """Fly to the target and stay there (also POSITION targets)."""

    @staticmethod
    def step(g: Guidance, s: VehicleState, lim: Limits, now: Now) -> Step:
        return Step(_to_target(s.pos_ned, g.target_ned_m, lim), g)


class Takeoff:
    @staticmethod
    def step(g: Guidance, s: VehicleState, lim: Limits, now: Now) -> Step:
        vel = _to_target(s.pos_ned, g.target_ned_m, lim)
        if abs(s.pos_ned[2] - g.target_ned_m[2]) < 0.5:
            return Step(vel, hold_here(g, s), (mavlink.MAV_SEVERITY_INFO, "Takeoff complete"))
        return Step(vel, g)


class Velocity:
    """ArduCopter's guided velocity: a position target advances at the commanded velocity and
    the position error (leashed to 2 m) is fed back, so holding vz = 0 holds the altitude."""

    LEASH_M = 2.0

    @staticmethod
    def step(g: Guidance, s: VehicleState, lim: Limits, now: Now) -> Step:
        timeout = lim.guid_timeout_s
        if (
            now.sim_s - g.last_setpoint_sim_s > timeout
            and now.wall_s - g.last_setpoint_wall_s > timeout
        ):
            g = replace(brake_hold(g, s, lim.accel), timed_out=True)
            text = (mavlink.MAV_SEVERITY_WARNING, "Guided: setpoint timeout, holding")
            return Step(_to_target(s.pos_ned, g.target_ned_m, lim), g, text)
        dt = 1.0 / TICK_HZ
        vn, ve, vd = g.vel_ned_mps
        sp = math.hypot(vn, ve)
        if sp > lim.v_xy:  # as ArduCopter: a faster setpoint is flown at WPNAV_SPEED
            vn, ve = vn * lim.v_xy / sp, ve * lim.v_xy / sp
        tn, te, td = g.target_ned_m
        tn, te, td = tn + vn * dt, te + ve * dt, td + vd * dt
        n, e, d = s.pos_ned
        leash = Velocity.LEASH_M
        tn, te, td = (
            n + max(-leash, min(leash, tn - n)),
            e + max(-leash, min(leash, te - e)),
            d + max(-leash, min(leash, td - d)),
        )
        k = 1.0
        vel = (vn + k * (tn - n), ve + k * (te - e), vd + k * (td - d))
        return Step(vel, replace(g, target_ned_m=(tn, te, td)))


class RtlClimb:
    @staticmethod
    def step(g: Guidance, s: VehicleState, lim: Limits, now: Now) -> Step:
        d = s.pos_ned[2]
        rtl_d = -max(lim.rtl_alt_m, -d)
        vel = (0.0, 0.0, _approach(rtl_d - d, lim.v_dn, lim.v_up, lim.accel))
        if abs(rtl_d - d) < 0.5:
            g = replace(g, kind=Sub.RTL_RETURN, target_ned_m=(0.0, 0.0, rtl_d))
        return Step(vel, g)


class RtlReturn:
    @staticmethod
    def step(g: Guidance, s: VehicleState, lim: Limits, now: Now) -> Step:
        vel = _to_target(s.pos_ned, g.target_ned_m, lim)
        n, e, _ = s.pos_ned
        if math.hypot(n - g.target_ned_m[0], e - g.target_ned_m[1]) < 1.0:
            g = replace(g, kind=Sub.LAND, target_ned_m=(0.0, 0.0, 0.0))
        return Step(vel, g)


class Land:
    """Descend over the target: LAND_SPEED below 10 m, faster (WPNAV_SPEED_DN) above."""

    @staticmethod
    def step(g: Guidance, s: VehicleState, lim: Limits, now: Now) -> Step:
        tn, te, _ = g.target_ned_m
        v_land = lim.land_speed if s.agl_m < 10.0 else max(lim.v_dn, lim.land_speed)
        hn, he, _ = _to_target(s.pos_ned, (tn, te, s.pos_ned[2]), lim)
        return Step((hn, he, v_land), g)


GUIDANCE = {
    Sub.IDLE: Idle,
    Sub.TAKEOFF: Takeoff,
    Sub.HOLD: Hold,
    Sub.POSITION: Hold,
    Sub.VELOCITY: Velocity,
    Sub.RTL_CLIMB: RtlClimb,
    Sub.RTL_RETURN: RtlReturn,
    Sub.LAND: Land,
}


# --- guidance math ---------------------------------------------------------------------------
def _approach(err_m: float, v_pos: float, v_neg: float, accel: float, kp: float = 1.0) -> float:
    """Speed toward a target `err_m` away on one axis: P near it, sqrt-braking profile, capped."""
    mag = abs(err_m)
    v = min(kp * mag, math.sqrt(2.0 * accel * mag))
    return min(v, v_pos) if err_m > 0 else -min(v, v_neg)


def _to_target(pos: Vec3, target: Vec3, lim: Limits) -> Vec3:
    """NED velocity toward `target`: horizontal along the line, vertical on its own axis."""
    dn, de = target[0] - pos[0], target[1] - pos[1]
    dist = math.hypot(dn, de)
    if dist > 1e-6:
        s = min(dist, math.sqrt(2.0 * lim.accel * dist), lim.v_xy)
        vn, ve = dn / dist * s, de / dist * s
    else:
        vn = ve = 0.0
    vd = _approach(target[2] - pos[2], lim.v_dn, lim.v_up, lim.accel)
    return vn, ve, vd
