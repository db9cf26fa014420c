"""Telemetry: a scheduler (message id → interval, due times, REQUEST_DATA_STREAM groups) and a
table message id → encoder, each a pure function of one `Snapshot` of the vehicle."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from pymavlink.dialects.v20 import common as mavlink

from sitl.airframe import GEAR_HEIGHT_M
from sitl.control import wrap_pi
from sitl.mavlink.autopilots import ModeEncoding
from sitl.modes import ARMABLE_MODES, Mode, Sub
from sitl.outbox import ENC
from sitl.state import VehicleState

C = mavlink
CAPABILITIES = (
    C.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | C.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | C.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | C.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | C.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | C.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | C.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | C.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | C.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
    | C.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
)
SENSORS = (
    C.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | C.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | C.MAV_SYS_STATUS_SENSOR_3D_MAG
    | C.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | C.MAV_SYS_STATUS_SENSOR_GPS
    | C.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | C.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | C.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | C.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | C.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | C.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | C.MAV_SYS_STATUS_AHRS
    | C.MAV_SYS_STATUS_SENSOR_BATTERY
)
PREARM = C.MAV_SYS_STATUS_PREARM_CHECK
GEOFENCE = C.MAV_SYS_STATUS_GEOFENCE

DEFAULT_INTERVALS_S: dict[int, float] = {
    C.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    C.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    C.MAVLINK_MSG_ID_HOME_POSITION: 1.0,
    C.MAVLINK_MSG_ID_GPS_RAW_INT: 0.2,
    C.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.1,
    C.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0.1,
    C.MAVLINK_MSG_ID_ATTITUDE: 0.1,
    C.MAVLINK_MSG_ID_VFR_HUD: 0.25,
    C.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    C.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
}
"""Telemetry streamed by default, message id → interval in sim seconds (positions at 10 Hz)."""

DATA_STREAMS: dict[int, tuple[int, ...]] = {
    C.MAV_DATA_STREAM_EXTENDED_STATUS: (
        C.MAVLINK_MSG_ID_SYS_STATUS,
        C.MAVLINK_MSG_ID_GPS_RAW_INT,
    ),
    C.MAV_DATA_STREAM_POSITION: (
        C.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        C.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    ),
    C.MAV_DATA_STREAM_EXTRA1: (C.MAVLINK_MSG_ID_ATTITUDE,),
    C.MAV_DATA_STREAM_EXTRA2: (C.MAVLINK_MSG_ID_VFR_HUD,),
    C.MAV_DATA_STREAM_EXTRA3: (
        C.MAVLINK_MSG_ID_BATTERY_STATUS,
        C.MAVLINK_MSG_ID_SYSTEM_TIME,
    ),
}
"""REQUEST_DATA_STREAM groups (the older stream-rate API many scripts still use). As in
ArduCopter, no group carries EXTENDED_SYS_STATE or HOME_POSITION: only SET_MESSAGE_INTERVAL
(or MAV_CMD_REQUEST_MESSAGE) gets them."""


@dataclass(frozen=True)
class Snapshot:
    """Everything the encoders read, taken when a message is made."""

    sysid: int
    sim_s: float
    start_unix_s: float
    state: VehicleState
    origin: object
    modes: ModeEncoding
    mode: Mode
    kind: Sub
    armed: bool
    landed: bool
    gcs_failsafe: bool
    fence_breached: bool
    throttle: float
    current_a: float
    """Battery current, A (0.3 when disarmed)."""
    consumed_mah: float
    batt_capacity_mah: float
    counters: object
    load_permille: int = 0
    ready: bool = True
    """Home set and a 3D fix (`Flight.ready`): before, no fix, no home, pre-arm unhealthy."""


# --- encoders: Snapshot → message ---------------------------------------------------------
def _t_ms(s: Snapshot) -> int:
    return int(s.sim_s * 1000) & 0xFFFFFFFF


def _yaw(s: Snapshot) -> float:
    return wrap_pi(s.state.att[2])


def _i16(x: float) -> int:
    return max(-32768, min(32767, int(round(x))))


def _alt_mm(s: Snapshot) -> int:
    return int(round((s.state.alt_amsl_m - GEAR_HEIGHT_M) * 1000))


def battery(s: Snapshot) -> tuple[float, float, int]:
    """(volts, amps, percent remaining)."""
    frac = max(0.0, 1.0 - s.consumed_mah / s.batt_capacity_mah)
    volts = 13.2 + 3.6 * frac - 0.01 * s.current_a
    return volts, s.current_a, int(round(frac * 100))


def heartbeat(s: Snapshot):
    if s.gcs_failsafe:
        status = C.MAV_STATE_CRITICAL
    elif s.armed:
        status = C.MAV_STATE_ACTIVE
    else:
        status = C.MAV_STATE_STANDBY
    return ENC.heartbeat_encode(
        type=C.MAV_TYPE_QUADROTOR,
        autopilot=s.modes.autopilot,
        base_mode=s.modes.base_mode(s.mode, s.armed),
        custom_mode=s.modes.custom_mode(s.mode, s.kind),
        system_status=status,
        mavlink_version=3,
    )


def autopilot_version(s: Snapshot):
    sw = (0 << 24) | (1 << 16) | (0 << 8) | C.FIRMWARE_VERSION_TYPE_DEV
    return ENC.autopilot_version_encode(
        capabilities=CAPABILITIES,
        flight_sw_version=sw,
        middleware_sw_version=0,
        os_sw_version=0,
        board_version=0,
        flight_custom_version=bytes(8),
        middleware_custom_version=bytes(8),
        os_custom_version=bytes(8),
        vendor_id=0,
        product_id=0,
        uid=s.sysid,
        uid2=bytes(18),
    )


def home_position(s: Snapshot):
    o = s.origin
    return ENC.home_position_encode(
        latitude=int(o.lat_deg * 1e7),
        longitude=int(o.lon_deg * 1e7),
        altitude=int(o.alt_m * 1000),
        x=0.0,
        y=0.0,
        z=0.0,
        q=[1.0, 0.0, 0.0, 0.0],
        approach_x=0.0,
        approach_y=0.0,
        approach_z=0.0,
        time_usec=int(s.sim_s * 1e6),
    )


def global_position_int(s: Snapshot):
    st = s.state
    vn, ve, vd = st.vel_ned
    return ENC.global_position_int_encode(
        time_boot_ms=_t_ms(s),
        lat=int(round(st.lat_deg * 1e7)),
        lon=int(round(st.lon_deg * 1e7)),
        alt=_alt_mm(s),
        relative_alt=int(round(-st.pos_ned[2] * 1000)),
        vx=_i16(vn * 100),
        vy=_i16(ve * 100),
        vz=_i16(vd * 100),
        hdg=int(math.degrees(_yaw(s)) * 100) % 36000,
    )


def local_position_ned(s: Snapshot):
    (n, e, d), (vn, ve, vd) = s.state.pos_ned, s.state.vel_ned
    return ENC.local_position_ned_encode(time_boot_ms=_t_ms(s), x=n, y=e, z=d, vx=vn, vy=ve, vz=vd)


def attitude(s: Snapshot):
    roll, pitch, _ = s.state.att
    p, q, r = s.state.rates
    return ENC.attitude_encode(
        time_boot_ms=_t_ms(s),
        roll=roll,
        pitch=pitch,
        yaw=_yaw(s),
        rollspeed=p,
        pitchspeed=q,
        yawspeed=r,
    )


def vfr_hud(s: Snapshot):
    vn, ve, vd = s.state.vel_ned
    gs = math.hypot(vn, ve)
    return ENC.vfr_hud_encode(
        airspeed=gs,
        groundspeed=gs,
        heading=int(math.degrees(_yaw(s))) % 360,
        throttle=int(s.throttle * 100) if s.armed else 0,
        alt=s.state.alt_amsl_m - GEAR_HEIGHT_M,
        climb=-vd,
    )


def gps_raw_int(s: Snapshot):
    vn, ve, _ = s.state.vel_ned
    gs = math.hypot(vn, ve)
    return ENC.gps_raw_int_encode(
        time_usec=int(s.sim_s * 1e6),
        fix_type=C.GPS_FIX_TYPE_3D_FIX if s.ready else C.GPS_FIX_TYPE_NO_FIX,
        lat=int(round(s.state.lat_deg * 1e7)),
        lon=int(round(s.state.lon_deg * 1e7)),
        alt=_alt_mm(s),
        eph=80,
        epv=120,
        vel=min(int(gs * 100), 65534),
        cog=int(math.degrees(math.atan2(ve, vn)) * 100) % 36000 if gs > 0.2 else 0,
        satellites_visible=14,
    )


def sys_status(s: Snapshot):
    c = s.counters
    health = SENSORS | GEOFENCE
    if s.fence_breached:
        health &= ~GEOFENCE
    if (s.ready and s.mode in ARMABLE_MODES and s.landed) or s.armed:
        health |= PREARM
    volts, amps, rem = battery(s)
    total = c.frames + c.bad_frames
    drop = int(10000 * c.bad_frames / total) if total else 0
    return ENC.sys_status_encode(
        onboard_control_sensors_present=SENSORS | GEOFENCE | PREARM,
        onboard_control_sensors_enabled=SENSORS | GEOFENCE | PREARM,
        onboard_control_sensors_health=health,
        load=s.load_permille,
        voltage_battery=int(volts * 1000),
        current_battery=int(amps * 100),
        battery_remaining=rem,
        drop_rate_comm=min(drop, 10000),
        errors_comm=min(c.bad_frames, 65535),
        errors_count1=min(c.refused, 65535),
        errors_count2=min(c.foreign, 65535),
        errors_count3=min(c.nacks, 65535),
        errors_count4=min(c.unsigned_refused, 65535),
    )


_LANDED_STATES = {Sub.TAKEOFF: C.MAV_LANDED_STATE_TAKEOFF, Sub.LAND: C.MAV_LANDED_STATE_LANDING}


def extended_sys_state(s: Snapshot):
    if s.landed:
        ls = C.MAV_LANDED_STATE_ON_GROUND
    else:
        ls = _LANDED_STATES.get(s.kind, C.MAV_LANDED_STATE_IN_AIR)
    return ENC.extended_sys_state_encode(vtol_state=C.MAV_VTOL_STATE_UNDEFINED, landed_state=ls)


def battery_status(s: Snapshot):
    volts, amps, rem = battery(s)
    return ENC.battery_status_encode(
        id=0,
        battery_function=C.MAV_BATTERY_FUNCTION_ALL,
        type=C.MAV_BATTERY_TYPE_LIPO,
        temperature=32767,
        voltages=[min(int(volts * 1000), 65534)] + [65535] * 9,
        current_battery=int(amps * 100),
        current_consumed=int(s.consumed_mah),
        energy_consumed=int(s.consumed_mah * 3.6 * 14.8 / 100),
        battery_remaining=rem,
    )


def system_time(s: Snapshot):
    return ENC.system_time_encode(
        time_unix_usec=int((s.start_unix_s + s.sim_s) * 1e6), time_boot_ms=_t_ms(s)
    )


ENCODERS = {
    C.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: global_position_int,
    C.MAVLINK_MSG_ID_LOCAL_POSITION_NED: local_position_ned,
    C.MAVLINK_MSG_ID_ATTITUDE: attitude,
    C.MAVLINK_MSG_ID_VFR_HUD: vfr_hud,
    C.MAVLINK_MSG_ID_GPS_RAW_INT: gps_raw_int,
    C.MAVLINK_MSG_ID_SYS_STATUS: sys_status,
    C.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: extended_sys_state,
    C.MAVLINK_MSG_ID_HOME_POSITION: home_position,
    C.MAVLINK_MSG_ID_BATTERY_STATUS: battery_status,
    C.MAVLINK_MSG_ID_SYSTEM_TIME: system_time,
}
"""Streamed messages: id → encoder (the keys of DEFAULT_INTERVALS_S)."""
REQUESTABLE = {
    **ENCODERS,
    C.MAVLINK_MSG_ID_AUTOPILOT_VERSION: autopilot_version,
    C.MAVLINK_MSG_ID_HEARTBEAT: heartbeat,
}
"""What MAV_CMD_REQUEST_MESSAGE can ask for."""


class LoadMeter:
    """Busy fraction of the vehicle's loop, in permille, over windows of >= 1 wall second."""

    def __init__(self, wall_s: float) -> None:
        self.busy_s = 0.0
        self.window = (wall_s, 0.0)
        self.permille = 0

    def sample(self, wall_s: float) -> int:
        w0, b0 = self.window
        if wall_s - w0 >= 1.0:
            self.permille = min(1000, int(1000 * (self.busy_s - b0) / (wall_s - w0)))
            self.window = (wall_s, self.busy_s)
        return self.permille


class Telemetry:
    """When each message is due (sim time) and what REQUEST_DATA_STREAM / intervals change."""

    def __init__(self, load: LoadMeter, stream_all: bool = True) -> None:
        """`stream_all`: every message of `DEFAULT_INTERVALS_S` streamed from the start (PX4's
        way, and the lenient mode); otherwise nothing until a client asks (ArduCopter's)."""
        self.intervals_s = dict(DEFAULT_INTERVALS_S) if stream_all else {}
        self.next_due_s = {m: 0.0 for m in self.intervals_s}
        self.next_heartbeat_s = 0.0
        self.load = load

    def encode(self, msgid: int, snap: Snapshot, wall_s: float):
        if msgid == C.MAVLINK_MSG_ID_SYS_STATUS:
            snap = replace(snap, load_permille=self.load.sample(wall_s))
        return REQUESTABLE[msgid](snap)

    def heartbeat_due(self, now: float) -> bool:
        if now + 1e-9 >= self.next_heartbeat_s:
            self.next_heartbeat_s += 1.0
            return True
        return False

    def due(self, now: float):
        """Message ids due at sim time `now`, each rescheduled (in schedule order)."""
        for msgid, interval in self.intervals_s.items():
            if now + 1e-9 >= self.next_due_s.get(msgid, 0.0):
                nxt = self.next_due_s.get(msgid, 0.0) + interval
                self.next_due_s[msgid] = nxt if nxt > now else now + interval
                yield msgid

    def interval_us(self, msgid: int) -> int:
        """GET_MESSAGE_INTERVAL's answer: µs, -1 when not streamed."""
        if msgid == C.MAVLINK_MSG_ID_HEARTBEAT:
            return 1_000_000
        interval = self.intervals_s.get(msgid)
        return -1 if interval is None else int(interval * 1e6)

    def set_interval(self, msgid_f: float, interval_us: float, now: float) -> tuple[int, str]:
        if not (math.isfinite(msgid_f) and math.isfinite(interval_us)):
            return C.MAV_RESULT_DENIED, "Interval: not finite"
        msgid = int(msgid_f)
        if msgid not in DEFAULT_INTERVALS_S:
            return C.MAV_RESULT_UNSUPPORTED, f"Interval: message {msgid} not streamed"
        if interval_us == -1:
            self.intervals_s.pop(msgid, None)
        elif interval_us == 0:
            self.intervals_s[msgid] = DEFAULT_INTERVALS_S[msgid]
        elif interval_us >= 5000:  # at most 200 Hz
            self.intervals_s[msgid] = interval_us / 1e6
        else:
            return C.MAV_RESULT_DENIED, f"Interval {interval_us:g} us out of range"
        self._align(msgid, now)
        return C.MAV_RESULT_ACCEPTED, ""

    def _align(self, msgid: int, now: float) -> None:
        """The message is next due at the first multiple of its interval from now, so messages
        at one rate go out on the same ticks (one instant), whenever each was asked for."""
        interval = self.intervals_s.get(msgid)
        if interval is not None:
            self.next_due_s[msgid] = math.ceil(now / interval - 1e-9) * interval

    def request_data_stream(self, m, now: float) -> None:
        if m.req_stream_id == C.MAV_DATA_STREAM_ALL:
            ids = tuple(i for g in DATA_STREAMS.values() for i in g)
        else:
            ids = DATA_STREAMS.get(m.req_stream_id, ())
        for msgid in ids:
            if not m.start_stop or m.req_message_rate == 0:
                self.intervals_s.pop(msgid, None)
            else:
                self.intervals_s[msgid] = 1.0 / min(max(m.req_message_rate, 1), 50)
                self._align(msgid, now)
