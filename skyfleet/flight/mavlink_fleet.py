"""`MavlinkFleet`: the agent side of the vehicle link — N autopilots flown over MAVLink 2.

It speaks common.xml MAVLink 2 over one UDP socket to ArduCopter- and PX4-style autopilots (the
`sitl` vehicles in either `--autopilot` encoding, or anything that flies like ArduCopter's GUIDED
or PX4's OFFBOARD mode): mode, arm, takeoff, velocity setpoints (SET_POSITION_TARGET_LOCAL_NED,
velocity only) streamed at ≥ 10 Hz of sim time, land and RTL; and it reads their telemetry into
the (N, …) arrays the fast path uses. Each vehicle's encoding is detected from its HEARTBEAT
(`flight.autopilots`: MAV_AUTOPILOT_PX4 → PX4's, anything else ArduCopter's).

Parts, each testable on its own:

- `TelemetryState` (pure): decoded messages in, arrays out — ENU position and velocity from the
  `FlightConfig` origin, armed, mode, landed, autopilot, home altitude, last heard,
  COMMAND_ACKs, the smallest separation.
- `SetpointShaper` (pure): desired velocities + positions → the setpoints to send: v_max norm
  clamp, Ruckig (a_max, j_max) from the last sent setpoint, and the d_min rule
  (`separation_limit`).
- `VehicleLink`: the one socket, address ↔ vehicle index, packing and per-datagram parsing.
- `MavlinkFleet`: wiring, the take-off/land procedures and the setpoint schedule.

Time: ``now_s`` is the caller's sim clock (a lockstep driver's slowest vehicle, or wall time ×
speed-up); the setpoint period is measured on it. ``advance`` (optional) is how blocking calls let
sim time pass: a lockstep driver's ``step``; without it they wait on the socket in wall time.
Blocking calls time out in wall seconds.
"""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pymavlink.dialects.v20 import common as mavlink2

from skyfleet.config import FlightConfig
from skyfleet.flight.autopilots import (
    ARDUPILOT,
    Autopilot,
    detect,
    home_amsl_from_position,
    takeoff_param7,
)
from skyfleet.flight.geo import geodetic_to_enu
from skyfleet.flight.separation import pairwise_distance_m
from skyfleet.flight.smoothing import RuckigSmoother
from skyfleet.flight.transports import Transport, UdpOut, open_transport, wait_readable

FloatArray = NDArray[np.float64]
Address = tuple[str, int]

# ArduCopter's custom_mode numbers; each vehicle's own encoding (ArduCopter's or PX4's) is
# its `flight.autopilots.Autopilot`.
GUIDED, LOITER, RTL, LAND = 4, 5, 6, 9
TAKING_OFF = mavlink2.MAV_LANDED_STATE_TAKEOFF
_GPI = mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
VELOCITY_ONLY_MASK = 0x0DC7
"""SET_POSITION_TARGET type_mask: use vx, vy, vz; ignore position, acceleration, yaw, yaw rate."""
VZ_MAX_MPS = 2.5
"""Vertical setpoints are clamped to ± this (ArduCopter's default WPNAV_SPEED_UP)."""
MIN_SETPOINT_HZ = 10.0
STREAM_BEFORE_GUIDED = 3
"""Setpoints streamed before asking for a guided mode that needs them (PX4's OFFBOARD)."""
V_MAX_SHRINK = 1e-5
"""Setpoints stay this fraction under v_max: the autopilot refuses one over v_max, and float32
rounding on the wire must not push a clamped vector over it."""
GCS_SYSID = 255
"""The system id of the fleet's heartbeat and commands: ArduPilot's SYSID_MYGCS default, the
only sender whose heartbeats its GCS failsafe counts."""
COMMAND_RETRY_WALL_S = 1.0
LANDED_BELOW_M = 0.3
"""Without EXTENDED_SYS_STATE: an armed vehicle is on the ground below this height above home."""
TELEMETRY_HZ = {
    mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
    mavlink2.MAVLINK_MSG_ID_HOME_POSITION: 1.0,
    mavlink2.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
}
"""What the fleet reads and asks every vehicle for on connect (SET_MESSAGE_INTERVAL), Hz: a
stock ArduCopter streams nothing unasked (its SRn_ rates default to 0), and only a message
interval gets EXTENDED_SYS_STATE and HOME_POSITION out of it. GLOBAL_POSITION_INT at the
setpoint rate or faster."""
DATA_STREAMS_HZ = {
    mavlink2.MAV_DATA_STREAM_POSITION: 10,
    mavlink2.MAV_DATA_STREAM_EXTENDED_STATUS: 2,
}
"""REQUEST_DATA_STREAM, the fallback for an autopilot that refuses message intervals."""
ASK_TIMEOUT_S = 3.0
"""Wall seconds to wait for each COMMAND_ACK, and for asked-for telemetry to arrive."""
SIGNING_KEY_BYTES = 32
WALL_WAIT_S = 0.002
"""Without ``advance``, how long a blocking call waits on the socket per turn, wall s."""
LAG_S = 0.5
"""How late the autopilot follows a velocity step (its velocity loop and position leash): the
separation rule looks this far ahead along each aircraft's measured velocity."""


# ===================================================================================== telemetry
class TelemetryState:
    """The fleet's state as last reported: feed it decoded messages with `update`."""

    def __init__(self, cfg: FlightConfig, n: int) -> None:
        self.cfg = cfg
        self.n = n
        nan3 = np.full((n, 3), np.nan)
        self.pos_enu_m: FloatArray = nan3.copy()
        """ENU position from the config origin (GLOBAL_POSITION_INT, AMSL − origin_alt_m), m."""
        self.vel_enu_mps: FloatArray = nan3.copy()
        """ENU velocity (GLOBAL_POSITION_INT), m/s."""
        self.alt_rel_m: FloatArray = np.full(n, np.nan)
        """Height above each vehicle's home (GLOBAL_POSITION_INT.relative_alt), m."""
        self.vehicle_time_s: FloatArray = np.full(n, np.nan)
        """The vehicle's own clock (time_boot_ms of its last position), s."""
        self.armed = np.zeros(n, dtype=bool)
        self.mode = np.full(n, -1, dtype=np.int64)
        """custom_mode of the last HEARTBEAT (-1: none yet)."""
        self.landed = np.zeros(n, dtype=bool)
        """EXTENDED_SYS_STATE.landed_state == ON_GROUND."""
        self.landed_state = np.zeros(n, dtype=np.int64)
        """EXTENDED_SYS_STATE.landed_state (MAV_LANDED_STATE: 0 unknown, 1 on ground, 2 in air,
        3 taking off, 4 landing)."""
        self.autopilot: list[Autopilot | None] = [None] * n
        """Each vehicle's encoding, from its HEARTBEAT.autopilot (None: no heartbeat yet)."""
        self.home_geo: FloatArray = np.full((n, 3), np.nan)
        """Home as HOME_POSITION last reported it: latitude, longitude (deg), altitude AMSL (m)."""
        self.home_amsl_m: FloatArray = np.full(n, np.nan)
        """Home's altitude AMSL (HOME_POSITION, else GLOBAL_POSITION_INT alt − relative_alt), m."""
        self._home_reported = np.zeros(n, dtype=bool)
        self.last_heard_s: FloatArray = np.full(n, -np.inf)
        self.heard = {
            k: np.zeros(n, dtype=bool) for k in ("HEARTBEAT", "POS", "EXT", "HOME", "GPS", "SYS")
        }
        self.landed_from_height = np.zeros(n, dtype=bool)
        """Vehicles that send no EXTENDED_SYS_STATE: landed is read from the armed bit and the
        height above home instead (`LANDED_BELOW_M`)."""
        self.fix_type = np.zeros(n, dtype=np.int64)
        """GPS_RAW_INT.fix_type (0: none heard; 3: 3D fix)."""
        self.prearm_ok = np.zeros(n, dtype=bool)
        """SYS_STATUS says the pre-arm checks pass (or the autopilot reports no such check)."""
        self.params: dict[tuple[int, str], float] = {}
        """(vehicle, name) → value of each PARAM_VALUE heard."""
        self.on_text: Callable[[int, str], None] | None = None
        """Called with each STATUSTEXT (vehicle, text): an autopilot's refusals, for the user."""
        self.acks: dict[tuple[int, int], int] = {}
        """(vehicle, MAV_CMD) → MAV_RESULT of the last COMMAND_ACK."""
        self.last_text = [""] * n
        """Each vehicle's last STATUSTEXT."""
        self.min_separation_m = math.inf
        self._handlers: dict[str, Callable[[int, object], None]] = {
            "HEARTBEAT": self._heartbeat,
            "GLOBAL_POSITION_INT": self._position,
            "EXTENDED_SYS_STATE": self._ext_state,
            "COMMAND_ACK": self._ack,
            "STATUSTEXT": self._text,
            "GPS_RAW_INT": self._gps,
            "PARAM_VALUE": self._param,
            "SYS_STATUS": self._sys_status,
            "HOME_POSITION": self._home,
        }

    def update(self, i: int, msg: object, now_s: float) -> None:
        """Take one message from vehicle ``i`` heard at sim time ``now_s``."""
        self.last_heard_s[i] = now_s
        handler = self._handlers.get(msg.get_type())  # type: ignore[attr-defined]
        if handler is not None:
            handler(i, msg)

    def known(self) -> NDArray[np.bool_]:
        """Vehicles whose heartbeat, position and landed state have all been heard."""
        landed_known = self.heard["EXT"] | self.landed_from_height
        return self.heard["HEARTBEAT"] & self.heard["POS"] & landed_known

    def ready_to_arm(self) -> NDArray[np.bool_]:
        """Home set, a 3D fix and the pre-arm checks passing: what a stock autopilot needs
        before it arms (as a GCS waits for them)."""
        fix = self.fix_type >= mavlink2.GPS_FIX_TYPE_3D_FIX
        return self.heard["HOME"] & fix & self.prearm_ok

    def update_separation(self) -> float:
        """Fold the current positions into the running minimum separation (pairs with at least
        one vehicle airborne and both positions known); returns the current smallest."""
        if self.n < 2:
            return math.inf
        d = pairwise_distance_m(self.pos_enu_m)
        both_parked = self.landed[:, None] & self.landed[None, :]
        d = np.where(both_parked | np.isnan(d), np.inf, d)
        now = float(d.min())
        self.min_separation_m = min(self.min_separation_m, now)
        return now

    def _heartbeat(self, i: int, m) -> None:
        ap = detect(m.autopilot)
        if ap is None:  # another component's heartbeat (a camera, a GCS): not the autopilot
            return
        self.autopilot[i] = ap
        self.armed[i] = bool(m.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
        self.mode[i] = m.custom_mode
        self.heard["HEARTBEAT"][i] = True

    def _position(self, i: int, m) -> None:
        f = self.cfg
        self.pos_enu_m[i] = geodetic_to_enu(
            m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3, f.origin_lat_deg, f.origin_lon_deg,
            f.origin_alt_m,
        )  # fmt: skip
        self.vel_enu_mps[i] = (m.vy * 0.01, m.vx * 0.01, -m.vz * 0.01)
        self.alt_rel_m[i] = m.relative_alt * 1e-3
        self.vehicle_time_s[i] = m.time_boot_ms * 1e-3
        if self.landed_from_height[i]:
            self.landed[i] = not self.armed[i] or self.alt_rel_m[i] < LANDED_BELOW_M
            self.landed_state[i] = (
                mavlink2.MAV_LANDED_STATE_ON_GROUND
                if self.landed[i]
                else mavlink2.MAV_LANDED_STATE_IN_AIR
            )
        if not self._home_reported[i]:
            self.home_amsl_m[i] = home_amsl_from_position(m.alt, m.relative_alt)
        self.heard["POS"][i] = True

    def _ext_state(self, i: int, m) -> None:
        self.landed_state[i] = m.landed_state
        self.landed[i] = m.landed_state == mavlink2.MAV_LANDED_STATE_ON_GROUND
        self.heard["EXT"][i] = True

    def _ack(self, i: int, m) -> None:
        if m.result != mavlink2.MAV_RESULT_IN_PROGRESS:
            self.acks[(i, m.command)] = m.result

    def _param(self, i: int, m) -> None:
        name = m.param_id
        name = name.decode(errors="replace") if isinstance(name, bytes) else name
        self.params[(i, name.rstrip("\x00"))] = float(m.param_value)

    def _gps(self, i: int, m) -> None:
        self.fix_type[i] = m.fix_type
        self.heard["GPS"][i] = True

    def _sys_status(self, i: int, m) -> None:
        check = mavlink2.MAV_SYS_STATUS_PREARM_CHECK
        present = bool(m.onboard_control_sensors_present & check)
        self.prearm_ok[i] = not present or bool(m.onboard_control_sensors_health & check)
        self.heard["SYS"][i] = True

    def _home(self, i: int, m) -> None:
        self.heard["HOME"][i] = True
        self.home_amsl_m[i] = m.altitude * 1e-3
        self.home_geo[i] = (m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3)
        self._home_reported[i] = True

    def _text(self, i: int, m) -> None:
        text = m.text
        self.last_text[i] = text.decode(errors="replace") if isinstance(text, bytes) else text
        if self.on_text is not None:
            self.on_text(i, self.last_text[i])


# ===================================================================================== take-over
TAKEOVER_GRACE_S = 3.0
"""A vehicle out of the guided mode it was put in is held this long (sim s) for it to come back
before it is told to land where it is."""
HOME_MOVED_M = 1.0
"""A reported home this far from the one at take-off (or 1 m in altitude) has been moved."""


class ModeWatch:
    """Notices, from telemetry, a vehicle that is no longer flown by this agent although nobody
    here told it so: it left the guided mode it was put in (another GCS, a mode switch on the
    radio, an autopilot failsafe), it disarmed in flight, or its home moved (HOME_POSITION).

    Pure: `update` is fed each turn's telemetry and returns the vehicles to land now. The rule
    (the same as `skyfleet fly`'s on a fault): a vehicle out of its mode is held — zero
    velocity, nothing new decided — and landed where it is unless it is back in its mode within
    `grace_s`; a disarmed one is given up at once (it can no longer be commanded). Every event
    is one entry in `faults` (vehicle, kind, sim time; ``back_at_s`` when it came back)."""

    def __init__(self, n: int, grace_s: float = TAKEOVER_GRACE_S) -> None:
        self.grace_s = grace_s
        self.watching = np.zeros(n, dtype=bool)
        self.out_since: FloatArray = np.full(n, np.nan)
        self.given_up = np.zeros(n, dtype=bool)
        self.home: FloatArray = np.full((n, 3), np.nan)
        self.faults: list[dict[str, object]] = []
        self._open: dict[int, dict[str, object]] = {}

    @property
    def held(self) -> NDArray[np.bool_]:
        """Vehicles held at zero velocity (out of their mode, or given up)."""
        return ~np.isnan(self.out_since) | self.given_up

    def start(self, idx: Sequence[int] | NDArray[np.intp], home_geo: FloatArray) -> None:
        """Watch these vehicles from now on (in their guided mode, armed, airborne)."""
        for i in map(int, idx):
            self.watching[i], self.given_up[i] = True, False
            self.out_since[i] = np.nan
            self.home[i] = home_geo[i]

    def stop(self) -> None:
        """This agent itself ends the flight (landing, RTL): nothing more is a take-over."""
        self.watching[:] = False

    def update(
        self,
        now_s: float,
        in_mode: NDArray[np.bool_],
        armed: NDArray[np.bool_],
        home_geo: FloatArray,
        mode: NDArray[np.int64],
    ) -> list[int]:
        land: list[int] = []
        for i in map(int, np.flatnonzero(self.watching)):
            if not armed[i]:
                self._fault(i, "disarmed", now_s)
                self.watching[i], self.given_up[i] = False, True
                continue
            if not in_mode[i]:
                if np.isnan(self.out_since[i]):
                    self.out_since[i] = now_s
                    self._fault(i, "taken_over", now_s, mode=int(mode[i]))
                elif now_s - self.out_since[i] >= self.grace_s - 1e-9:
                    self.watching[i], self.given_up[i] = False, True
                    self._open[i]["landed_at_s"] = round(float(now_s), 3)
                    land.append(i)
            elif not np.isnan(self.out_since[i]):
                self.out_since[i] = np.nan
                self._open[i]["back_at_s"] = round(float(now_s), 3)
            self._home_moved(i, home_geo[i], now_s)
        return land

    def _home_moved(self, i: int, geo: FloatArray, now_s: float) -> None:
        old = self.home[i]
        if np.isnan(geo).any():
            return
        if np.isnan(old).any():
            self.home[i] = geo
            return
        north = (geo[0] - old[0]) * 111_320.0
        east = (geo[1] - old[1]) * 111_320.0 * math.cos(math.radians(old[0]))
        if math.hypot(north, east) > HOME_MOVED_M or abs(geo[2] - old[2]) > HOME_MOVED_M:
            self._fault(i, "home_changed", now_s)
            self.home[i] = geo

    def _fault(self, i: int, kind: str, now_s: float, **detail: object) -> None:
        entry: dict[str, object] = {"vehicle": i, "kind": kind, "at_s": round(float(now_s), 3)}
        entry.update(detail)
        self.faults.append(entry)
        self._open[i] = entry


# ====================================================================================== shaping
def separation_limit(
    vel_enu_mps: FloatArray,
    pos_enu_m: FloatArray,
    d_min_m: float,
    margin_m: float,
    a_brake_mps2: float,
    active: NDArray[np.bool_] | None = None,
    measured_enu_mps: FloatArray | None = None,
    lag_s: float = 0.0,
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Limit each active aircraft's speed towards every neighbour so the pair can still stop
    outside d_min + margin; returns (velocities, limited mask).

    A pair with gap g = d − (d_min + margin) lets each aircraft close on the other at most at
    √(a_brake·g) (each brakes within half the gap at a_brake), so inside d_min + margin no
    velocity closes on a neighbour at all. The autopilot follows a setpoint late: the gap is
    first shortened by ``lag_s`` × the aircraft's measured closing speed (``measured_enu_mps``).
    An aircraft whose projections still leave it closing on someone (several neighbours) is held
    at zero velocity, which closes on nobody. Only pairs inside the radius where the limit can
    bind are looked at.
    """
    n = len(vel_enu_mps)
    vel = vel_enu_mps.copy()
    limited = np.zeros(n, dtype=bool)
    act = np.ones(n, dtype=bool) if active is None else active
    if n < 2:
        return vel, limited
    meas = np.zeros_like(vel) if measured_enu_mps is None else np.nan_to_num(measured_enu_mps)
    v_reach = float(np.max(np.linalg.norm(vel, axis=1), initial=0.0))
    v_meas = float(np.max(np.linalg.norm(meas, axis=1), initial=0.0))
    radius = d_min_m + margin_m + v_reach * v_reach / a_brake_mps2 + lag_s * v_meas + 1e-9
    d = pairwise_distance_m(pos_enu_m)  # NaN (position unknown) is never near
    ii, jj = np.nonzero((d < radius) & (d > 0.0) & act[:, None])
    if ii.size == 0:
        return vel, limited
    unit = (pos_enu_m[jj] - pos_enu_m[ii]) / d[ii, jj][:, None]
    lead_m = lag_s * np.maximum(np.einsum("ij,ij->i", meas[ii], unit), 0.0)
    gap_m = d[ii, jj] - d_min_m - margin_m - lead_m
    c_max = np.sqrt(a_brake_mps2 * np.maximum(gap_m, 0.0))
    for _ in range(3):
        for k in range(ii.size):
            i = ii[k]
            excess = float(vel[i] @ unit[k]) - c_max[k]
            if excess > 0.0:
                vel[i] -= excess * unit[k]
                limited[i] = True
    closing = np.einsum("ij,ij->i", vel[ii], unit) > c_max + 1e-9
    vel[ii[closing]] = 0.0
    return vel, limited


class SetpointShaper:
    """Desired ENU velocities → setpoints: v_max clamp, Ruckig from the last sent setpoint
    (a_max, j_max over one period), v_max clamp again, the d_min rule, vz clamp."""

    def __init__(
        self, cfg: FlightConfig, n: int, period_s: float, margin_m: float, lag_s: float = LAG_S
    ) -> None:
        self.cfg = cfg
        self.n = n
        self.period_s = period_s
        self.margin_m = margin_m
        self.lag_s = lag_s
        self.v_lim_mps: FloatArray = np.full(n, cfg.v_max_mps * (1.0 - V_MAX_SHRINK))
        """Each aircraft's speed limit (v_max, or the autopilot's own cap where lower)."""
        self._ruckig = RuckigSmoother(2 * n, period_s, cfg.a_max_mps2, cfg.j_max_mps3)
        self.vel_xy_mps: FloatArray = np.zeros((n, 2))
        """Horizontal velocity of the last setpoint (Ruckig's state)."""
        self.acc_xy_mps2: FloatArray = np.zeros((n, 2))
        self.limited = np.zeros(n, dtype=bool)
        """Aircraft whose last setpoint the d_min rule changed."""

    def reset(self, i: int, vel_xy_mps: ArrayLike) -> None:
        """Start aircraft ``i``'s smoothing from ``vel_xy_mps`` at zero acceleration."""
        v = np.nan_to_num(np.asarray(vel_xy_mps, dtype=float)[:2])
        self.vel_xy_mps[i] = self._clamp(v[None, :], i)[0]
        self.acc_xy_mps2[i] = 0.0

    def limit(self, i: int, v_max_mps: float) -> None:
        """Aircraft ``i`` flies at most ``v_max_mps``."""
        self.v_lim_mps[i] = v_max_mps * (1.0 - V_MAX_SHRINK)

    def _clamp(self, xy: FloatArray, rows: slice | int = slice(None)) -> FloatArray:
        norm = np.hypot(xy[:, 0], xy[:, 1])
        lim = np.atleast_1d(self.v_lim_mps[rows])
        return xy * np.minimum(1.0, lim / np.maximum(norm, 1e-300))[:, None]

    def shape(
        self,
        desired_enu_mps: ArrayLike,
        pos_enu_m: FloatArray,
        active: NDArray[np.bool_],
        measured_enu_mps: FloatArray | None = None,
        traffic: tuple[FloatArray, FloatArray] | None = None,
    ) -> FloatArray:
        """This period's setpoints (N, 3), ENU m/s, from the desired velocities and the reported
        positions (and velocities); updates the smoothing state of ``active``. ``traffic``:
        (positions, velocities) of other aircraft that are not flown here (what a node hears
        of its neighbours), kept d_min from as the fleet's own are."""
        want = np.asarray(desired_enu_mps, dtype=float)
        if want.shape != (self.n, 3) or not np.all(np.isfinite(want)):
            raise ValueError(f"desired velocities must be finite, shape ({self.n}, 3)")
        target = self._clamp(want[:, :2])
        _, v, a = self._ruckig.step(
            np.zeros(2 * self.n), self.vel_xy_mps.ravel(), self.acc_xy_mps2.ravel(), target.ravel()
        )
        xy = self._clamp(v.reshape(self.n, 2))
        acc = a.reshape(self.n, 2)
        out = np.column_stack([xy, np.clip(want[:, 2], -VZ_MAX_MPS, VZ_MAX_MPS)])
        cfg = self.cfg
        pos, meas, act = pos_enu_m, measured_enu_mps, active
        if traffic is not None and len(traffic[0]):
            t_pos, t_vel = (np.asarray(x, dtype=float).reshape(-1, 3) for x in traffic)
            own = np.zeros_like(out) if meas is None else meas
            out, pos = np.vstack([out, t_vel]), np.vstack([pos, t_pos])
            meas = np.vstack([own, t_vel])
            act = np.concatenate([active, np.zeros(len(t_pos), dtype=bool)])
        out, limited = separation_limit(
            out, pos, cfg.d_min_m, self.margin_m, cfg.a_max_mps2, act, meas, self.lag_s,
        )  # fmt: skip
        out, limited = out[: self.n], limited[: self.n]
        acc[limited] = 0.0
        self.vel_xy_mps[active] = out[active, :2]
        self.acc_xy_mps2[active] = acc[active]
        self.limited = limited & active
        return out


# ========================================================================================= link
def parse_address(addr: Address | str) -> Address:
    """``("host", port)``, ``"udpout:HOST:PORT"`` or ``"HOST:PORT"`` → (IPv4 address, port)."""
    if isinstance(addr, str):
        host, _, port_text = addr.removeprefix("udpout:").rpartition(":")
        if not host or not port_text.isdigit():
            raise ValueError(f"vehicle address {addr!r}: expected udpout:HOST:PORT")
        port = int(port_text)
    else:
        host, port = addr[0], int(addr[1])
    if not 1 <= port <= 65535:
        raise ValueError(f"vehicle address {addr!r}: port outside 1..65535")
    return socket.gethostbyname(host), port


def read_signing_key(path: str) -> bytes:
    """A vehicle's MAVLink 2 signing key from a file: 32 raw bytes or 64 hex digits; ValueError
    saying what the file holds otherwise (OSError if it cannot be read)."""
    with open(path, "rb") as f:
        raw = f.read(4096)
    if len(raw) != SIGNING_KEY_BYTES:
        try:
            raw = bytes.fromhex(raw.decode("ascii").strip())
        except (UnicodeDecodeError, ValueError):
            raw = b""
    if len(raw) != SIGNING_KEY_BYTES:
        raise ValueError("expected a 32-byte key (raw, or as 64 hex digits)")
    return raw


def _unix_stamp() -> int:
    """MAVLink signing time now: 10 µs units since 2015-01-01 UTC."""
    return max(int((time.time() - 1_420_070_400) * 100_000), 0)


class VehicleLink:
    """N vehicles, each over its own transport (`flight.transports`: udpout, udpin, tcp,
    serial): send to vehicle i, receive (i, message) pairs. A datagram is parsed on its own; a
    byte stream (tcp, serial) through a parser that keeps a frame cut between two reads.

    With ``signing_keys`` (one 32-byte key per vehicle) every frame to vehicle i is MAVLink 2
    signed with its key, stamped from the wall clock, and only frames from it signed with that
    key are taken (pymavlink's check; unsigned telemetry is dropped)."""

    def __init__(
        self,
        addresses: Sequence[Address | str],
        source_system: int,
        signing_keys: Sequence[bytes] | None = None,
    ) -> None:
        urls = [a if isinstance(a, str) else f"udpout:{a[0]}:{int(a[1])}" for a in addresses]
        if len(set(urls)) != len(urls):
            raise ValueError("vehicle addresses must be distinct")
        if signing_keys is not None and len(signing_keys) != len(urls):
            raise ValueError(f"{len(signing_keys)} signing keys for {len(urls)} vehicles")
        self.transports: list[Transport] = []
        try:
            for url in urls:
                self.transports.append(open_transport(url))
        except ValueError:
            self.close()
            raise
        self.names = [t.name for t in self.transports]
        """Each vehicle's link as a URL (for messages)."""
        self.addresses: list[Address | None] = [
            t.peer if isinstance(t, UdpOut) else None for t in self.transports
        ]
        """udpout vehicles' (host, port); None for the other transports."""
        keys = list(signing_keys) if signing_keys is not None else [None] * len(urls)
        self.signed = signing_keys is not None
        self._tx = [self._endpoint(source_system, k) for k in keys]
        """Each vehicle's packer (its own signing stream and sequence)."""
        self._rx = [self._endpoint(0, k) for k in keys]
        for p in self._rx:
            p.robust_parsing = True
        self.mav = self._tx[0]
        """Builds messages (``…_encode``); `send` packs them with the vehicle's own packer."""
        self.sysid = [0] * len(urls)
        """Each vehicle's system id, learnt from its first autopilot HEARTBEAT (0: not yet)."""

    @staticmethod
    def _endpoint(source_system: int, key: bytes | None) -> mavlink2.MAVLink:
        mav = mavlink2.MAVLink(
            None, srcSystem=source_system, srcComponent=mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER
        )
        if key is not None:
            if len(key) != SIGNING_KEY_BYTES:
                raise ValueError(f"signing key of {len(key)} bytes: expected 32")
            mav.signing.secret_key = bytes(key)
            mav.signing.sign_outgoing = True
            mav.signing.timestamp = _unix_stamp()
        return mav

    def send(self, i: int, msg: object) -> None:
        mav = self._tx[i]
        if self.signed:
            mav.signing.timestamp = max(mav.signing.timestamp, _unix_stamp())
        buf = msg.pack(mav)  # type: ignore[attr-defined]
        mav.seq = (mav.seq + 1) % 256
        self.transports[i].send(bytes(buf))

    def receive(self, limit: int = 100_000) -> list[tuple[int, object]]:
        """Every waiting message from the vehicles."""
        out: list[tuple[int, object]] = []
        for i, t in enumerate(self.transports):
            for data in t.receive():
                out.extend((i, m) for m in self._parse(i, data, t.stream))
                if len(out) >= limit:
                    return out
        return out

    def _parse(self, i: int, data: bytes, stream: bool) -> list[object]:
        p = self._rx[i]
        if not stream:
            p.buf, p.buf_index = bytearray(), 0
        try:
            msgs = p.parse_buffer(data) or []
        except mavlink2.MAVError:
            return []
        good = []
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                continue
            if not self.sysid[i] and m.get_type() == "HEARTBEAT":
                if m.autopilot != mavlink2.MAV_AUTOPILOT_INVALID:
                    self.sysid[i] = m.get_srcSystem()
            if self.sysid[i] and m.get_srcSystem() == self.sysid[i]:
                good.append(m)
        return good

    def wait(self, seconds: float) -> None:
        wait_readable(self.transports, seconds)

    def close(self) -> None:
        for t in self.transports:
            t.close()


# ======================================================================================== fleet
class FleetError(RuntimeError):
    """A vehicle did not answer, refused a command, or did not get where it was sent in time."""


class FleetStream:
    """N vehicles over MAVLink 2: telemetry, the setpoint stream, commands and waiting (the
    procedures that use them are `MavlinkFleet`'s).

    ``addresses``: one per vehicle, ``("127.0.0.1", port)`` or ``"udpout:HOST:PORT"``.
    ``now_s``: sim time, s. ``advance(dt_s)``: let sim time pass by ``dt_s`` while a blocking
    call waits (a `LockstepDriver.step`); None: wait on the socket in wall time.
    ``margin_m``: added to d_min by the separation rule (default 2 m + one period at v_max).
    ``signing_keys``: one MAVLink 2 signing key per vehicle (`VehicleLink`); None: unsigned.
    """

    def __init__(
        self,
        addresses: Sequence[Address | str],
        cfg: FlightConfig,
        now_s: Callable[[], float],
        source_system: int = GCS_SYSID,
        *,
        advance: Callable[[float], object] | None = None,
        margin_m: float | None = None,
        signing_keys: Sequence[bytes] | None = None,
    ) -> None:
        if not addresses:
            raise ValueError(f"{type(self).__name__} needs at least one vehicle address")
        self.cfg = cfg
        self.n = len(addresses)
        self.now_s = now_s
        self.advance = advance
        self.period_s = 1.0 / max(cfg.setpoint_hz, MIN_SETPOINT_HZ)
        self.margin_m = 2.0 + cfg.v_max_mps * self.period_s if margin_m is None else margin_m
        self.link = VehicleLink(addresses, source_system, signing_keys)
        self.state = TelemetryState(cfg, self.n)
        self.shaper = SetpointShaper(cfg, self.n, self.period_s, self.margin_m)
        self.engaged = np.zeros(self.n, dtype=bool)
        """Vehicles that get the setpoint stream (in GUIDED and airborne after `take_off`)."""
        self.desired_enu_mps: FloatArray = np.zeros((self.n, 3))
        self.last_setpoint_enu_mps: FloatArray = np.zeros((self.n, 3))
        self._next_due_s = -math.inf
        self._sent = np.zeros(self.n, dtype=np.int64)
        self._first_sent_s = np.full(self.n, np.nan)
        self._last_sent_s = np.full(self.n, np.nan)
        self._hb_wall_s = -math.inf
        self._hb_sim_s = -math.inf
        self.watch = ModeWatch(self.n)
        """Take-overs noticed since `take_off` (`ModeWatch`)."""
        self.traffic: Callable[[], tuple[FloatArray, FloatArray]] | None = None
        """Other aircraft not flown here, (positions, velocities) ENU: kept d_min from too."""
        self.autopilot_v_max_mps: FloatArray = np.full(self.n, np.nan)
        """Each vehicle's own guided speed cap (WPNAV_SPEED, MPC_XY_VEL_MAX), m/s (NaN: unread)."""
        self.link_timeout_s: FloatArray = np.full(self.n, np.nan)
        """How long each vehicle's guided mode flies on without a setpoint (GUID_TIMEOUT,
        COM_OF_LOSS_T), s (NaN: unread)."""

    # --- telemetry, as arrays -------------------------------------------------------------
    pos_enu_m = property(lambda self: self.state.pos_enu_m)
    vel_enu_mps = property(lambda self: self.state.vel_enu_mps)
    armed = property(lambda self: self.state.armed)
    mode = property(lambda self: self.state.mode)
    landed = property(lambda self: self.state.landed)
    last_heard_s = property(lambda self: self.state.last_heard_s)

    def poll(self) -> int:
        """Keep the GCS heartbeat going (1 Hz of sim or wall time, whichever comes first) and
        take every waiting message; returns how many were taken. Never blocks."""
        now = self.now_s()
        wall = time.monotonic()
        if wall - self._hb_wall_s >= 1.0 or not now - self._hb_sim_s < 1.0:
            hb = self.link.mav.heartbeat_encode(
                mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0
            )
            for i in range(self.n):
                self.link.send(i, hb)
            self._hb_wall_s, self._hb_sim_s = wall, now
        msgs = self.link.receive()
        for i, m in msgs:
            self.state.update(i, m, now)
        if msgs:
            self.state.update_separation()
        return len(msgs)

    def min_separation_m(self) -> float:
        """Smallest distance between two vehicles (one at least airborne) seen so far, m."""
        return self.state.min_separation_m

    # --- setpoints ------------------------------------------------------------------------
    def command(self, vel_enu_mps: ArrayLike) -> None:
        """Set the desired ENU velocities (N, 3), m/s; `tick` shapes and streams them."""
        v = np.array(vel_enu_mps, dtype=float)
        if v.shape != (self.n, 3) or not np.all(np.isfinite(v)):
            raise ValueError(f"vel_enu_mps must be finite with shape ({self.n}, 3)")
        self.desired_enu_mps = v

    def hold(self) -> None:
        """Desire zero velocity everywhere (shaped down at a_max / j_max)."""
        self.desired_enu_mps = np.zeros((self.n, 3))

    def brake(self) -> None:
        """Zero velocity everywhere from the next setpoint on, not shaped down: every setpoint
        sent from now until the next `command` is exactly zero (the autopilot brakes)."""
        self.hold()
        for i in range(self.n):
            self.shaper.reset(i, (0.0, 0.0))

    def tick(self) -> int:
        """If a setpoint period of sim time has passed, send every engaged vehicle its shaped
        setpoint; returns the number sent."""
        now = self.now_s()
        if now < self._next_due_s - 1e-6 or not self.engaged.any():
            return 0
        # A steady schedule (a late setpoint is caught up on the next turn); more than two
        # periods late (a stall, or the first setpoint): restart it from now.
        late = now - self._next_due_s > 2.0 * self.period_s
        self._next_due_s = now + self.period_s if late else self._next_due_s + self.period_s
        stamp_ms = int(now * 1000) & 0xFFFFFFFF if math.isfinite(now) else 0
        s = self.state
        self._guard(now)
        desired = np.where(self.watch.held[:, None], 0.0, self.desired_enu_mps)
        traffic = None if self.traffic is None else self.traffic()
        out = self.shaper.shape(desired, s.pos_enu_m, self.engaged, s.vel_enu_mps, traffic)
        for i in map(int, np.flatnonzero(self.engaged)):
            ve, vn, vu = out[i]
            self.link.send(
                i,
                self.link.mav.set_position_target_local_ned_encode(
                    stamp_ms, self.link.sysid[i], 1,
                    mavlink2.MAV_FRAME_LOCAL_NED, VELOCITY_ONLY_MASK,
                    0, 0, 0, vn, ve, -vu, 0, 0, 0, 0, 0,
                ),
            )  # fmt: skip
            if self._sent[i] == 0:
                self._first_sent_s[i] = now
            self._sent[i] += 1
            self._last_sent_s[i] = now
        self.last_setpoint_enu_mps = out
        return int(self.engaged.sum())

    def _guard(self, now: float) -> None:
        """The take-over rule (`ModeWatch`): a vehicle held is braked at once; one given up
        leaves the stream, and is told to land where it is (not waited for)."""
        s = self.state
        before = self.watch.held.copy()
        land = self.watch.update(now, self.in_mode("guided"), s.armed, s.home_geo, s.mode)
        for i in map(int, np.flatnonzero(self.watch.held & ~before)):
            self.shaper.reset(i, (0.0, 0.0))
        for i in land:
            self.link.send(
                i,
                self.link.mav.command_long_encode(
                    self.link.sysid[i], 1, mavlink2.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0
                ),
            )
        self.engaged &= ~self.watch.given_up

    @property
    def autopilot(self) -> list[str | None]:
        """Each vehicle's autopilot encoding, "ardupilot" or "px4" (None: no HEARTBEAT yet)."""
        return [None if ap is None else ap.name for ap in self.state.autopilot]

    def encoding(self, i: int) -> Autopilot:
        """Vehicle ``i``'s encoding (ArduCopter's until its HEARTBEAT says otherwise)."""
        return self.state.autopilot[i] or ARDUPILOT

    def in_mode(self, which: str) -> NDArray[np.bool_]:
        """Vehicles whose reported mode is their encoding's ``which`` ("guided", "hold",
        "land", "rtl", "takeoff")."""
        out = np.zeros(self.n, dtype=bool)
        for i in range(self.n):
            ap = self.encoding(i)
            mode = getattr(ap, which)
            out[i] = mode is not None and ap.is_mode(int(self.state.mode[i]), mode)
        return out

    def restart_setpoint_count(self) -> None:
        """Measure `setpoint_hz` from now on (e.g. after a take-off's own setpoints)."""
        self._sent[:] = 0
        self._first_sent_s[:] = np.nan
        self._last_sent_s[:] = np.nan

    def setpoint_hz(self) -> FloatArray:
        """Per-vehicle mean setpoint rate in sim time since its first setpoint (NaN: < 2)."""
        span = self._last_sent_s - self._first_sent_s
        with np.errstate(divide="ignore", invalid="ignore"):
            hz = (self._sent - 1) / span
        return np.where((self._sent >= 2) & (span > 0), hz, np.nan)

    # --- waiting ----------------------------------------------------------------------------
    def spin(self) -> None:
        """One turn of the loop: poll, tick, let a period of sim time pass (or wait a little)."""
        self.poll()
        self.tick()
        self._pause()

    def _pause(self) -> None:
        if self.advance is not None:
            self.advance(self.period_s)
        else:
            self.link.wait(WALL_WAIT_S)

    def run_for(self, duration_s: float) -> None:
        """Spin for ``duration_s`` of sim time."""
        end = self.now_s() + duration_s
        while self.now_s() < end - 1e-6:
            self.spin()

    def wait_for(self, ready: Callable[[], NDArray[np.bool_]], timeout_s: float, what: str) -> None:
        """Spin until ``ready()`` holds for every vehicle; FleetError naming those that did not
        after ``timeout_s`` wall seconds."""
        deadline = time.monotonic() + timeout_s
        while True:
            self.poll()
            ok = ready()
            if ok.all():
                return
            if time.monotonic() > deadline:
                raise FleetError(f"{what}: {self._describe(np.flatnonzero(~ok))}")
            self.tick()
            self._pause()

    def _describe(self, idx: NDArray[np.intp]) -> str:
        s = self.state
        parts = []
        for i in idx[:4]:
            text = f"; last text {s.last_text[i]!r}" if s.last_text[i] else ""
            parts.append(
                f"vehicle {i + 1} ({self.link.names[i]}) mode {s.mode[i]} armed {bool(s.armed[i])} "
                f"landed {bool(s.landed[i])} alt {s.alt_rel_m[i]:.1f} m{text}"
            )
        more = f" and {len(idx) - 4} more" if len(idx) > 4 else ""
        return ", ".join(parts) + more

    def try_command(self, idx: Sequence[int] | NDArray[np.intp], cmd: int, *params: float,
                    timeout_s: float = 10.0) -> dict[int, int | None]:  # fmt: skip
        """COMMAND_LONG ``cmd`` to the vehicles ``idx`` at once; waits (resending once a wall
        second) until each has answered or ``timeout_s`` passed: vehicle → MAV_RESULT, None
        for no COMMAND_ACK."""
        idx = [int(i) for i in idx]
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        acks = self.state.acks
        for i in idx:
            acks.pop((i, cmd), None)
        sent_at = dict.fromkeys(idx, -math.inf)

        def acked() -> NDArray[np.bool_]:
            ok = np.ones(self.n, dtype=bool)
            for i in idx:
                ok[i] = (i, cmd) in acks
                if not ok[i] and time.monotonic() - sent_at[i] >= COMMAND_RETRY_WALL_S:
                    sent_at[i] = time.monotonic()
                    msg = self.link.mav.command_long_encode(self.link.sysid[i], 1, cmd, 0, *p)
                    self.link.send(i, msg)
            return ok

        try:
            self.wait_for(acked, timeout_s, "")
        except FleetError:
            pass
        return {i: acks.get((i, cmd)) for i in idx}

    def send_command(self, idx: Sequence[int] | NDArray[np.intp], cmd: int, *params: float,
                     timeout_s: float = 10.0) -> None:  # fmt: skip
        """`try_command`, raising FleetError on a refusal or a timeout."""
        got = self.try_command(idx, cmd, *params, timeout_s=timeout_s)
        silent = [i for i, r in got.items() if r is None]
        if silent:
            raise FleetError(
                f"no COMMAND_ACK for MAV_CMD {cmd}: {self._describe(np.array(silent))}"
            )
        acks = self.state.acks
        refused = [i for i, r in got.items() if r != mavlink2.MAV_RESULT_ACCEPTED]
        if refused:
            i = refused[0]
            raise FleetError(
                f"vehicle {i + 1} refused MAV_CMD {cmd} (MAV_RESULT {acks[(i, cmd)]}"
                + (f", {self.state.last_text[i]!r})" if self.state.last_text[i] else ")")
            )

    def close(self) -> None:
        self.link.close()


class MavlinkFleet(FleetStream):
    """N vehicles over MAVLink 2: procedures (connect, take off, land) and the setpoint stream.

    ``addresses``: one per vehicle, ``("127.0.0.1", port)`` or ``"udpout:HOST:PORT"``.
    ``now_s``: sim time, s. ``advance(dt_s)``: let sim time pass by ``dt_s`` while a blocking
    call waits (a `LockstepDriver.step`); None: wait on the socket in wall time.
    ``margin_m``: added to d_min by the separation rule (default 2 m + one period at v_max).
    Each vehicle is flown in its own autopilot's encoding (`autopilot`), detected from its
    HEARTBEAT: ArduCopter's GUIDED or PX4's OFFBOARD.
    """

    def set_mode(self, idx: Sequence[int] | NDArray[np.intp], which: str) -> None:
        """DO_SET_MODE each vehicle of ``idx`` into its encoding's ``which`` mode ("guided",
        "hold", "land", "rtl"), vehicles of one encoding at once; waits for the ACKs and
        raises FleetError on a refusal."""
        groups: dict[tuple[float, ...], list[int]] = {}
        for i in map(int, idx):
            ap = self.encoding(i)
            groups.setdefault(ap.mode_command(getattr(ap, which)), []).append(i)
        for params, members in groups.items():
            self.send_command(members, mavlink2.MAV_CMD_DO_SET_MODE, *params)

    # --- procedures ---------------------------------------------------------------------------
    def connect(self, timeout_s: float = 10.0) -> None:
        """Wait for every vehicle's HEARTBEAT (sending ours first); FleetError names the first
        vehicle that did not answer."""
        try:
            self.wait_for(lambda: self.state.heard["HEARTBEAT"].copy(), timeout_s, "no HEARTBEAT")
        except FleetError:
            i = int(np.argmin(self.state.heard["HEARTBEAT"]))
            raise FleetError(
                f"vehicle {i + 1} at {self.link.names[i]} sent no HEARTBEAT in {timeout_s:g} s"
            ) from None
        self.request_telemetry()
        self.read_limits()

    def request_telemetry(self, timeout_s: float = ASK_TIMEOUT_S) -> None:
        """Ask every vehicle for what the fleet reads (`TELEMETRY_HZ`), as MAVProxy and QGC do
        on connect: SET_MESSAGE_INTERVAL for each message; a vehicle that refuses or ignores it
        gets REQUEST_DATA_STREAM instead. Then wait until each vehicle's position and landed
        state arrive; a vehicle that sends no EXTENDED_SYS_STATE has its landed state read
        from its armed bit and height (`LANDED_BELOW_M`); one without a position is a
        FleetError naming the message."""
        every = range(self.n)
        refused: set[int] = set()
        for msgid, hz in TELEMETRY_HZ.items():
            if msgid == _GPI:
                hz = max(hz, 1.0 / self.period_s)  # at least the setpoint rate
            got = self.try_command(
                every, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, msgid, 1e6 / hz, timeout_s=timeout_s
            )
            refused |= {i for i, r in got.items() if r != mavlink2.MAV_RESULT_ACCEPTED}
        for i in sorted(refused):
            for stream, rate in DATA_STREAMS_HZ.items():
                msg = self.link.mav.request_data_stream_encode(
                    self.link.sysid[i], 1, stream, rate, 1
                )
                self.link.send(i, msg)
        s = self.state
        try:
            self.wait_for(lambda: s.heard["POS"] & s.heard["EXT"], timeout_s, "")
        except FleetError:
            pass
        no_pos = np.flatnonzero(~s.heard["POS"])
        if no_pos.size:
            i = int(no_pos[0])
            raise FleetError(
                f"vehicle {i + 1} ({self.link.names[i]}): no GLOBAL_POSITION_INT after asking for "
                "it (SET_MESSAGE_INTERVAL, REQUEST_DATA_STREAM)"
            )
        s.landed_from_height |= ~s.heard["EXT"]

    def read_limits(self, timeout_s: float = ASK_TIMEOUT_S) -> None:
        """Each vehicle's own guided speed cap and setpoint timeout (its encoding's parameters,
        PARAM_REQUEST_READ): the setpoints stay within min(v_max, the cap)
        (`autopilot_v_max_mps`; NaN where the parameter did not come)."""
        names = {
            i: (self.encoding(i).speed_param[0], self.encoding(i).link_timeout_param)
            for i in range(self.n)
        }
        params = self.state.params
        deadline = time.monotonic() + timeout_s
        asked = -math.inf
        while True:
            missing = [(i, n) for i, ns in names.items() for n in ns if (i, n) not in params]
            if not missing or time.monotonic() > deadline:
                break
            if time.monotonic() - asked >= COMMAND_RETRY_WALL_S:
                asked = time.monotonic()
                for i, name in missing:
                    msg = self.link.mav.param_request_read_encode(
                        self.link.sysid[i], 1, name.encode(), -1
                    )
                    self.link.send(i, msg)
            self.poll()
            self._pause()
        for i, (speed, timeout) in names.items():
            unit = self.encoding(i).speed_param[1]
            cap = params.get((i, speed), math.nan) * unit
            self.autopilot_v_max_mps[i] = cap
            self.link_timeout_s[i] = params.get((i, timeout), math.nan)
            if math.isfinite(cap) and cap > 0.0:
                self.shaper.limit(i, min(cap, self.cfg.v_max_mps))

    def take_off(self, alt_m: ArrayLike, tol_m: float = 1.0, timeout_s: float = 120.0) -> None:
        """Bring every vehicle into its guided mode (ArduCopter's GUIDED, PX4's OFFBOARD), armed
        and airborne, then stream setpoints to it.

        A landed vehicle: arm, NAV_TAKEOFF to ``alt_m[i]`` above its home (PX4: sent AMSL, as
        home's altitude + ``alt_m[i]``), done within ``tol_m``. An airborne one (any mode):
        taken over where it is (``alt_m`` ignored). ArduCopter enters GUIDED first; PX4 climbs
        in AUTO.TAKEOFF and enters OFFBOARD last, once zero-velocity setpoints are streaming
        (it refuses OFFBOARD without them). The fleet then holds (zero desired velocity)."""
        alt = np.broadcast_to(np.asarray(alt_m, dtype=float), (self.n,))
        s = self.state
        self.wait_for(s.known, timeout_s, "no state (HEARTBEAT, position, landed)")
        ground = np.flatnonzero(s.landed)
        late = np.array([self.encoding(i).stream_before_guided for i in range(self.n)])
        self.set_mode(np.flatnonzero(~self.in_mode("guided") & ~late), "guided")
        if ground.size:
            self.arm_when_ready(ground, timeout_s)
            for k in map(int, ground):
                p7 = self._takeoff_param7(k, float(alt[k]))
                self.send_command([k], mavlink2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, p7)
        climbing = np.zeros(self.n, dtype=bool)
        climbing[ground] = True

        def ready() -> NDArray[np.bool_]:
            # A setpoint would end a climb early: wait until the takeoff reports complete.
            done = (np.abs(s.alt_rel_m - alt) <= tol_m) & (s.landed_state != TAKING_OFF)
            up = ~climbing | (done & ~self.in_mode("takeoff"))
            return (self.in_mode("guided") | late) & s.armed & ~s.landed & up

        self.wait_for(ready, timeout_s, "not airborne in the guided mode")
        self.hold()
        for i in range(self.n):
            self.shaper.reset(i, s.vel_enu_mps[i, :2])
        self.engaged[:] = True
        rest = np.flatnonzero(~self.in_mode("guided"))
        if rest.size:  # PX4: the stream first, then OFFBOARD
            due = self._sent + STREAM_BEFORE_GUIDED
            self.wait_for(lambda: self._sent >= due, timeout_s, "setpoint stream not started")
            self.set_mode(rest, "guided")
            self.wait_for(lambda: self.in_mode("guided"), timeout_s, "not in the guided mode")
        self.watch.start(range(self.n), s.home_geo)

    def arm_when_ready(self, idx: NDArray[np.intp], timeout_s: float) -> None:
        """Arm the vehicles ``idx`` as a GCS operator would: wait until each reports its home,
        a 3D fix and its pre-arm checks passing, then arm, and while the autopilot still
        refuses (its STATUSTEXT says why: `TelemetryState.on_text`) try again once a second
        until ``timeout_s`` (wall) has passed."""
        s = self.state
        want = np.zeros(self.n, dtype=bool)
        want[idx] = True
        self.wait_for(
            lambda: s.ready_to_arm() | ~want,
            timeout_s,
            "not ready to arm (home, 3D fix, pre-arm checks)",
        )
        deadline = time.monotonic() + timeout_s
        left = [int(i) for i in idx]
        while left:
            got = self.try_command(
                left, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout_s=ASK_TIMEOUT_S
            )
            left = [i for i, r in got.items() if r != mavlink2.MAV_RESULT_ACCEPTED]
            if not left:
                return
            if time.monotonic() > deadline:
                i = left[0]
                text = f" ({s.last_text[i]!r})" if s.last_text[i] else ""
                raise FleetError(f"vehicle {i + 1} refused to arm for {timeout_s:g} s{text}")
            self.run_for(1.0)

    def _takeoff_param7(self, i: int, alt_m: float) -> float:
        try:
            return takeoff_param7(self.encoding(i), alt_m, float(self.state.home_amsl_m[i]))
        except ValueError as err:
            raise FleetError(f"vehicle {i + 1}: {err}") from None

    def land(self, timeout_s: float = 10.0) -> None:
        """MAV_CMD_NAV_LAND to every vehicle (each lands where it is); the stream stops."""
        self.engaged[:] = False
        self.watch.stop()
        self.send_command(range(self.n), mavlink2.MAV_CMD_NAV_LAND, timeout_s=timeout_s)

    def rtl(self, timeout_s: float = 10.0) -> None:
        """MAV_CMD_NAV_RETURN_TO_LAUNCH to every vehicle; the stream stops."""
        self.engaged[:] = False
        self.watch.stop()
        self.send_command(range(self.n), mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH, timeout_s=timeout_s)

    def leave(self, how: str = "land", timeout_s: float = 180.0) -> None:
        """End the flight: stop where each vehicle is, then land there ("land") or return
        home ("rtl"), and wait until every one is landed and disarmed (`FleetError` if one is
        not within `timeout_s`)."""
        self.brake()
        (self.rtl if how == "rtl" else self.land)(timeout_s=10.0)
        self.wait_landed(timeout_s=timeout_s)

    def wait_landed(self, timeout_s: float = 180.0) -> None:
        """Spin until every vehicle reports landed and disarmed."""
        s = self.state
        self.wait_for(lambda: s.landed & ~s.armed, timeout_s, "not landed and disarmed")
