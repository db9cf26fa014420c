"""SET_POSITION_TARGET_LOCAL_NED / GLOBAL_INT decoding: pure functions from a message to a
checked `Setpoint` (or `Refused`), and from a setpoint plus the vehicle's pose to NED targets."""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from sitl.mavlink import Refused
from sitl.modes import Now
from sitl.state import Vec3

# SET_POSITION_TARGET_* type_mask bits.
POS_IGNORE = 0b111
VEL_IGNORE = 0b111 << 3
ACC_IGNORE = 0b111 << 6
YAW_IGNORE = 1 << 10
YAW_RATE_IGNORE = 1 << 11

BODY_FRAMES = (
    mavlink.MAV_FRAME_BODY_NED,
    mavlink.MAV_FRAME_BODY_OFFSET_NED,
    mavlink.MAV_FRAME_BODY_FRD,
)
LOCAL_FRAMES = (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_OFFSET_NED, *BODY_FRAMES)
ABSOLUTE_ALT_FRAMES = (mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL)
RELATIVE_ALT_FRAMES = (
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
)
MAX_VZ_MPS = 10.0
MAX_POS_M = 50_000.0


@dataclass(frozen=True)
class Setpoint:
    """A checked setpoint in its frame: a position target (pos) or else a velocity; yaw or rate."""

    frame: int
    pos: Vec3 | None
    vel: Vec3 | None
    yaw: float | None
    yaw_rate: float | None


def decode_local(m, v_max_mps: float) -> Setpoint:
    if m.coordinate_frame not in LOCAL_FRAMES:
        raise Refused()
    return _decode(m, m.coordinate_frame, (m.x, m.y, m.z), v_max_mps)


def decode_global(m, origin, v_max_mps: float) -> Setpoint:
    """A global target as a LOCAL_NED one (relative altitudes from home)."""
    frame = m.coordinate_frame
    pos = (0.0, 0.0, 0.0)
    if not (m.type_mask & POS_IGNORE) == POS_IGNORE:
        if frame in ABSOLUTE_ALT_FRAMES:
            alt = m.alt
        elif frame in RELATIVE_ALT_FRAMES:
            alt = m.alt + origin.alt_m
        else:
            raise Refused()
        lat, lon = m.lat_int / 1e7, m.lon_int / 1e7
        if not (math.isfinite(alt) and -90 <= lat <= 90 and -180 <= lon <= 180):
            raise Refused()
        pos = origin.to_ned_m(lat, lon, alt)
    return _decode(m, mavlink.MAV_FRAME_LOCAL_NED, pos, v_max_mps)


def _decode(m, frame: int, pos: Vec3, v_max_mps: float) -> Setpoint:
    mask = m.type_mask
    use_pos = (mask & POS_IGNORE) == 0
    use_vel = (mask & VEL_IGNORE) == 0
    part_pos = 0 < (mask & POS_IGNORE) < POS_IGNORE
    part_vel = 0 < (mask & VEL_IGNORE) >> 3 < 7
    if part_pos or part_vel or not (use_pos or use_vel):
        raise Refused()  # accelerations alone, or half a vector: not supported
    vel = (m.vx, m.vy, m.vz)
    use_yaw = not (mask & YAW_IGNORE)
    use_yaw_rate = not (mask & YAW_RATE_IGNORE) and not use_yaw
    checks = list(pos if use_pos else ()) + list(vel if use_vel else ())
    checks += [m.yaw] if use_yaw else []
    checks += [m.yaw_rate] if use_yaw_rate else []
    if not all(math.isfinite(x) for x in checks):
        raise Refused()
    if use_vel and (math.hypot(vel[0], vel[1]) > v_max_mps or abs(vel[2]) > MAX_VZ_MPS):
        raise Refused()
    if use_pos and max(abs(x) for x in pos) > MAX_POS_M:
        raise Refused()
    if use_yaw_rate and abs(m.yaw_rate) > 2 * math.pi:
        raise Refused()
    return Setpoint(
        frame=frame,
        pos=pos if use_pos else None,
        vel=vel,
        yaw=m.yaw if use_yaw else None,
        yaw_rate=m.yaw_rate if use_yaw_rate else None,
    )


def resolve(sp: Setpoint, pos_ned: Vec3, yaw: float) -> tuple[Vec3 | None, Vec3]:
    """(position target or None, velocity) in local NED: body frames rotate by heading only,
    offset frames add the current position, as ArduCopter."""
    vel = sp.vel
    pos = sp.pos
    body = sp.frame in BODY_FRAMES
    cy, sy = math.cos(yaw), math.sin(yaw)
    if body:
        vel = (vel[0] * cy - vel[1] * sy, vel[0] * sy + vel[1] * cy, vel[2])
    if pos is not None and sp.frame != mavlink.MAV_FRAME_LOCAL_NED:
        n, e, d = pos_ned
        if body:
            pos = (pos[0] * cy - pos[1] * sy, pos[0] * sy + pos[1] * cy, pos[2])
        pos = (n + pos[0], e + pos[1], d + pos[2])
    return pos, vel


def on_setpoint_local(h, m, addr) -> None:
    _follow(h, decode_local(m, h.cfg.v_max_mps))


def on_setpoint_global(h, m, addr) -> None:
    _follow(h, decode_global(m, h.origin, h.cfg.v_max_mps))


def _follow(h, sp: Setpoint) -> None:
    s = h.flight.state
    pos, vel = resolve(sp, s.pos_ned, s.att[2])
    h.flight.follow(pos, vel, sp.yaw, sp.yaw_rate, Now(h.sim_s, h.wall_s()))
