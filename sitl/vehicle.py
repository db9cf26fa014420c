"""One simulated vehicle: JSBSim F450 + cascaded controller + MAVLink 2 autopilot endpoint.

The vehicle speaks ArduCopter's dialect of common.xml: HEARTBEAT with MAV_AUTOPILOT_ARDUPILOTMEGA
and ArduCopter custom modes, COMMAND_LONG/INT with COMMAND_ACK, SET_MODE, telemetry streams with
adjustable intervals, SET_POSITION_TARGET_LOCAL_NED / GLOBAL_INT, the parameter and mission
protocols, and the GUIDED-timeout, GCS-lost and fence failsafes. It listens on one UDP port and
answers whoever sends to it (as ArduPilot SITL's `udpin`), so a client connects with
`udpout:127.0.0.1:<port>` and sends first (any message; a GCS heartbeat is usual).

Frames: local NED is relative to the spawn point on the ground (the "EKF origin", which is also
home); geodetic is WGS-84 lat/lon with altitude above mean sea level.

Time: everything on the wire and in the logic is sim time (`time_boot_ms` included). Timeouts on
things that come from outside (setpoints, GCS heartbeats) fire only when the link has been
silent for the timeout on both the sim clock and the wall clock, so a wall-clock client of an
accelerated vehicle is not declared lost, and an accelerated client of a lockstep vehicle is not
either.
"""

from __future__ import annotations

import math
import select
import signal
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from sitl.airframe import GEAR_HEIGHT_M, Airframe, AirframeConfig
from sitl.clock import LockstepClock, WallClock
from sitl.control import ControlConfig, Controller, wrap_pi
from sitl.geo import GeoOrigin
from sitl.params import ParamTable, default_params

# --- ArduCopter custom modes (ArduCopter/mode.h) -----------------------------------------
STABILIZE, ALT_HOLD, AUTO, GUIDED, LOITER, RTL, LAND, BRAKE = 0, 2, 3, 4, 5, 6, 9, 17
MODE_NAMES = {
    STABILIZE: "STABILIZE",
    ALT_HOLD: "ALT_HOLD",
    AUTO: "AUTO",
    GUIDED: "GUIDED",
    LOITER: "LOITER",
    RTL: "RTL",
    LAND: "LAND",
    BRAKE: "BRAKE",
}
FLYABLE_MODES = {GUIDED, LOITER, RTL, LAND, BRAKE}
"""Modes this vehicle can fly without a pilot's sticks (others are refused)."""
ARMABLE_MODES = {GUIDED, LOITER}
"""Modes that allow arming (ArduCopter refuses arming in RTL, LAND, BRAKE, AUTO)."""

FORCE_MAGIC = 21196
"""param2 of MAV_CMD_COMPONENT_ARM_DISARM that forces arm/disarm (ArduPilot and PX4)."""

# SET_POSITION_TARGET_* type_mask bits.
POS_IGNORE = 0b111
VEL_IGNORE = 0b111 << 3
ACC_IGNORE = 0b111 << 6
YAW_IGNORE = 1 << 10
YAW_RATE_IGNORE = 1 << 11

CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
)

SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
)
PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK
GEOFENCE = mavlink.MAV_SYS_STATUS_GEOFENCE

DEFAULT_INTERVALS_S: dict[int, float] = {
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 1.0,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 0.2,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.1,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0.1,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 0.1,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: 0.25,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
}
"""Telemetry streamed by default, message id → interval in sim seconds (positions at 10 Hz)."""

DATA_STREAMS: dict[int, tuple[int, ...]] = {
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: (
        mavlink.MAVLINK_MSG_ID_SYS_STATUS,
        mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
        mavlink.MAVLINK_MSG_ID_GPS_RAW_INT,
    ),
    mavlink.MAV_DATA_STREAM_POSITION: (
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    ),
    mavlink.MAV_DATA_STREAM_EXTRA1: (mavlink.MAVLINK_MSG_ID_ATTITUDE,),
    mavlink.MAV_DATA_STREAM_EXTRA2: (mavlink.MAVLINK_MSG_ID_VFR_HUD,),
    mavlink.MAV_DATA_STREAM_EXTRA3: (
        mavlink.MAVLINK_MSG_ID_BATTERY_STATUS,
        mavlink.MAVLINK_MSG_ID_SYSTEM_TIME,
    ),
}
"""REQUEST_DATA_STREAM groups (the older stream-rate API many scripts still use)."""

MAX_PEERS = 16
PARAM_LIST_PERIOD_S = 1.0
"""Shortest wall-clock interval between two full parameter lists sent to one sender."""
DEBUG = False
"""Tests set this to re-raise handler errors instead of counting them."""
TICK_HZ = 50.0
"""Rate of mode logic, failsafes and telemetry scheduling (= the velocity loop)."""
LOCKSTEP_QUANTUM_S = 0.1
"""Under lockstep a vehicle may run this far (5 ticks) ahead of the slowest one."""


@dataclass(frozen=True)
class Fence:
    """The scenario area as a geofence: a rectangle east × north from a geodetic corner."""

    corner_lat_deg: float
    corner_lon_deg: float
    size_east_m: float
    size_north_m: float

    def __post_init__(self) -> None:
        if not (self.size_east_m > 0 and self.size_north_m > 0):
            raise ValueError(
                f"fence size {self.size_east_m} x {self.size_north_m} m: both must be > 0"
            )


@dataclass(frozen=True)
class VehicleConfig:
    """Everything a vehicle process is told on its command line."""

    instance: int = 0
    """Instance number I: port = base_port + 10 I, sysid = I + 1."""
    base_port: int = 14550
    bind_host: str = "127.0.0.1"
    lat_deg: float = 47.397742
    """Spawn point (and home) latitude, deg."""
    lon_deg: float = 8.545594
    """Spawn point (and home) longitude, deg."""
    ground_alt_m: float = 488.0
    """Terrain altitude AMSL at the spawn point, m."""
    spawn_agl_m: float = 0.0
    """0: spawn disarmed on the ground; > 0: spawn armed, hovering at this height in LOITER."""
    yaw_deg: float = 0.0
    """Initial heading, deg from north."""
    physics_hz: float = 250.0
    speedup: float = 1.0
    """Sim time per wall time (ignored under lockstep)."""
    lockstep_file: str | None = None
    lockstep_index: int = 0
    v_max_mps: float = 25.0
    """v_max: the largest accepted velocity setpoint and the speed limit, m/s."""
    fence: Fence | None = None
    extra_out: tuple[tuple[str, int], ...] = ()
    """Extra destinations that always get telemetry (ArduPilot SITL's --out)."""

    def __post_init__(self) -> None:
        if not (0 <= self.instance <= 254):
            raise ValueError(
                f"instance = {self.instance}: must be in 0..254 (sysid = instance + 1)"
            )
        port = self.base_port + 10 * self.instance
        if not (1024 <= self.base_port and port <= 65535):
            raise ValueError(
                f"base_port = {self.base_port}, instance {self.instance}: "
                f"port {port} outside 1024..65535"
            )
        if not (-90 < self.lat_deg < 90 and -180 <= self.lon_deg <= 180):
            raise ValueError(f"spawn ({self.lat_deg}, {self.lon_deg}) is not a lat/lon in degrees")
        if not (0.0 <= self.spawn_agl_m <= 1000.0):
            raise ValueError(f"spawn_agl_m = {self.spawn_agl_m}: must be in [0, 1000] m")
        if not (0.0 < self.v_max_mps <= 100.0):
            raise ValueError(f"v_max_mps = {self.v_max_mps}: must be in (0, 100] m/s")
        if self.physics_hz % TICK_HZ:
            raise ValueError(f"physics_hz = {self.physics_hz} must be a multiple of {TICK_HZ:g} Hz")

    @property
    def port(self) -> int:
        return self.base_port + 10 * self.instance

    @property
    def sysid(self) -> int:
        return self.instance + 1


@dataclass
class Counters:
    """Bad-input counters, reported in SYS_STATUS (errors_comm, errors_count1..3)."""

    bad_frames: int = 0
    """Malformed, truncated, bad-CRC or unknown-id frames and raw garbage (errors_comm)."""
    refused: int = 0
    """Well-formed but refused: NaN / out-of-range setpoints and parameters (errors_count1)."""
    foreign: int = 0
    """Messages addressed to another system or component, dropped (errors_count2)."""
    frames: int = 0
    """All good frames received."""
    nacks: int = 0
    """COMMAND_ACKs sent with a result other than ACCEPTED (errors_count3)."""


@dataclass
class Guidance:
    """What the vehicle is trying to do in its current mode."""

    kind: str = "idle"
    """idle | takeoff | hold | velocity | position | rtl_climb | rtl_return | land"""
    target_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    vel_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_rad: float | None = None
    yaw_rate_rps: float = 0.0
    last_setpoint_sim_s: float = 0.0
    last_setpoint_wall_s: float = 0.0
    timed_out: bool = False


@dataclass
class Mission:
    """Stored items per mission type (0 mission, 1 fence, 2 rally); upload state."""

    items: dict[int, list] = field(default_factory=lambda: {0: [], 1: [], 2: []})
    upload_type: int = -1
    upload_count: int = 0
    upload_items: list = field(default_factory=list)
    upload_peer: tuple | None = None


class Vehicle:
    """The autopilot. `run()` is the process's main loop; `tick()` and `handle()` are testable."""

    def __init__(
        self,
        config: VehicleConfig,
        sock: socket.socket | None = None,
        wall_s: Callable[[], float] = time.monotonic,
    ) -> None:
        """`wall_s` is the wall clock the link timeouts read (passed in so tests can drive it);
        the sim clock is the airframe's."""
        self.cfg = config
        self.wall_s = wall_s
        self.sysid = config.sysid
        self.origin = GeoOrigin(config.lat_deg, config.lon_deg, config.ground_alt_m)
        self.airframe = Airframe(
            AirframeConfig(config.physics_hz),
            config.lat_deg,
            config.lon_deg,
            config.ground_alt_m,
            config.spawn_agl_m,
            math.radians(config.yaw_deg),
        )
        self.ctl = Controller(ControlConfig(physics_hz=config.physics_hz, vel_hz=TICK_HZ))
        self.params = ParamTable(
            default_params(
                self.sysid, config.speedup if not config.lockstep_file else 0.0, config.v_max_mps
            )
        )
        if config.lockstep_file:
            self.clock: WallClock | LockstepClock = LockstepClock(
                config.lockstep_file, config.lockstep_index, LOCKSTEP_QUANTUM_S
            )
        else:
            self.clock = WallClock(config.speedup)
        self.mav = mavlink.MAVLink(None, srcSystem=self.sysid, srcComponent=1)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        if sock is None:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.bind((config.bind_host, config.port))
        sock.setblocking(False)
        self.sock = sock
        self.peers: dict[tuple, float] = {}
        self._param_list_sent: dict[tuple, float] = {}
        self.counters = Counters()
        self.sim_s = 0.0
        self.ticks = 0
        self.start_unix_s = time.time()
        self.running = True
        # Flight state.
        self.armed = config.spawn_agl_m > 0.0
        self.landed = config.spawn_agl_m <= 0.0
        self.mode = LOITER if self.armed else GUIDED
        self.guid = Guidance()
        self.armed_on_ground_s = 0.0
        self.touchdown_s = 0.0
        self.last_gcs_sim_s: float | None = None
        self.last_gcs_wall_s = 0.0
        self.gcs_failsafe = False
        self.fence_breached = False
        self._fence_reported = False
        self.mission = Mission()
        self.consumed_mah = 0.0
        self.busy_s = 0.0
        self.load_window = (time.monotonic(), 0.0)
        self.load_permille = 0
        self.intervals_s = dict(DEFAULT_INTERVALS_S)
        self.next_due_s = {m: 0.0 for m in self.intervals_s}
        self.next_heartbeat_s = 0.0
        self._pending_params: list[tuple[int, tuple]] = []
        self._refresh_state()
        if self.armed:
            self._hold_here()
        self.handlers: dict[str, Callable] = {
            "HEARTBEAT": self._on_heartbeat,
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_MODE": self._on_set_mode,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_setpoint_local,
            "SET_POSITION_TARGET_GLOBAL_INT": self._on_setpoint_global,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "MISSION_REQUEST_LIST": self._on_mission_request_list,
            "MISSION_REQUEST_INT": self._on_mission_request,
            "MISSION_REQUEST": self._on_mission_request,
            "MISSION_COUNT": self._on_mission_count,
            "MISSION_ITEM_INT": self._on_mission_item,
            "MISSION_ITEM": self._on_mission_item,
            "MISSION_CLEAR_ALL": self._on_mission_clear_all,
            "MISSION_SET_CURRENT": self._on_mission_set_current,
            "REQUEST_DATA_STREAM": self._on_request_data_stream,
            "TIMESYNC": self._on_timesync,
        }

    # ======================================================================================
    # Main loop
    # ======================================================================================
    def run(self) -> None:
        """Advance physics against the clock and serve the socket until `stop()`."""
        tick_s = 1.0 / TICK_HZ
        steps_per_tick = self.ctl.decimation
        clock = self.clock
        try:
            while self.running:
                t0 = time.monotonic()
                allowed = clock.allowed_s(self.sim_s)
                done = 0
                while self.sim_s + tick_s <= allowed + 1e-9 and done < 10:
                    self.tick(steps_per_tick)
                    done += 1
                    clock.publish(self.sim_s)
                self.poll_socket()
                self.busy_s += time.monotonic() - t0
                if done == 0:
                    wait = clock.wall_wait_s(self.sim_s, self.sim_s + tick_s)
                    if wait > 0:
                        select.select([self.sock], [], [], wait)
        finally:
            clock.close()
            self.sock.close()

    def stop(self, *_args) -> None:
        self.running = False

    def install_signal_handlers(self) -> None:
        signal.signal(signal.SIGTERM, self.stop)
        signal.signal(signal.SIGINT, self.stop)

    # ======================================================================================
    # Physics + guidance, one 50 Hz tick
    # ======================================================================================
    def tick(self, steps: int) -> None:
        """One logic tick: guidance → velocity loop → `steps` physics steps → telemetry."""
        self._refresh_state()
        self._failsafes()
        vel_sp, yaw_sp, yaw_rate_sp = self._guidance()
        af, ctl = self.airframe, self.ctl
        motors_on = self.armed and self.guid.kind != "idle"
        if motors_on:
            roll, pitch, yaw = self.att
            ctl.velocity(vel_sp, self.vel_ned, yaw, yaw_sp, yaw_rate_sp, roll, pitch)
        idle = 0.08 if self.armed else 0.0
        for _ in range(steps):
            if motors_on:
                roll, pitch, yaw = af.attitude_rad()
                p, q, r = af.rates_frd_rps()
                af.step(*ctl.esc(roll, pitch, yaw, p, q, r))
            else:
                af.step(idle, idle, idle, idle)
        self.sim_s = af.time_s
        self.ticks += 1
        self.consumed_mah += af.current_a() * (steps * af.dt_s) / 3.6
        self._telemetry()

    def _refresh_state(self) -> None:
        af = self.airframe
        self.lat_deg, self.lon_deg, self.alt_amsl_m = af.geodetic()
        self.pos_ned = self.origin.to_ned_m(
            self.lat_deg, self.lon_deg, self.alt_amsl_m - GEAR_HEIGHT_M
        )
        self.vel_ned = af.vel_ned_mps()
        self.att = af.attitude_rad()
        self.rates = af.rates_frd_rps()
        self.agl_m = af.agl_m()

    # --- modes ---------------------------------------------------------------------------
    def _hold_here(self) -> None:
        g = self.guid
        g.kind = "hold"
        g.target_ned_m = self.pos_ned
        g.yaw_rad = self.att[2]
        g.yaw_rate_rps = 0.0

    def _set_mode(self, mode: int) -> tuple[int, str]:
        """Switch mode; returns (MAV_RESULT, reason)."""
        if mode not in MODE_NAMES:
            return mavlink.MAV_RESULT_UNSUPPORTED, f"mode {mode} unknown"
        if mode not in FLYABLE_MODES:
            return mavlink.MAV_RESULT_DENIED, f"{MODE_NAMES[mode]} needs a pilot; not supported"
        if mode == self.mode:
            return mavlink.MAV_RESULT_ACCEPTED, ""
        self.mode = mode
        self.gcs_failsafe = False
        if not self.armed or self.landed:
            self.guid.kind = "idle"
        elif mode in (GUIDED, LOITER, BRAKE):
            self._hold_here()
        elif mode == RTL:
            self.guid.kind = "rtl_climb"
            self.guid.yaw_rad = self.att[2]
        elif mode == LAND:
            self.guid.kind = "land"
            self.guid.target_ned_m = self.pos_ned
            self.guid.yaw_rad = self.att[2]
        self.statustext(mavlink.MAV_SEVERITY_INFO, f"Mode {MODE_NAMES[mode]}")
        return mavlink.MAV_RESULT_ACCEPTED, ""

    def _arm(self, arm: bool, force: bool) -> tuple[int, str]:
        if arm:
            if self.armed:
                return mavlink.MAV_RESULT_ACCEPTED, ""
            if not force and self.params["ARMING_CHECK"]:
                if self.mode not in ARMABLE_MODES:
                    return (
                        mavlink.MAV_RESULT_FAILED,
                        f"PreArm: Mode {MODE_NAMES[self.mode]} not armable",
                    )
                if not self.landed:
                    return mavlink.MAV_RESULT_FAILED, "PreArm: not landed"
            self.armed = True
            self.armed_on_ground_s = self.sim_s
            self.guid.kind = "idle"
            self.ctl.reset()
            self.statustext(mavlink.MAV_SEVERITY_INFO, "Arming motors")
            return mavlink.MAV_RESULT_ACCEPTED, ""
        if not self.armed:
            return mavlink.MAV_RESULT_ACCEPTED, ""
        if not self.landed and not force:
            return mavlink.MAV_RESULT_FAILED, "Disarm refused: flying"
        self._disarm("Disarming motors")
        return mavlink.MAV_RESULT_ACCEPTED, ""

    def _disarm(self, why: str) -> None:
        self.armed = False
        self.guid.kind = "idle"
        self.ctl.reset()
        self.statustext(mavlink.MAV_SEVERITY_INFO, why)

    def _takeoff(self, alt_rel_m: float) -> tuple[int, str]:
        if not math.isfinite(alt_rel_m) or not (1.0 <= alt_rel_m <= self.params["FENCE_ALT_MAX"]):
            return mavlink.MAV_RESULT_DENIED, f"Takeoff altitude {alt_rel_m:g} m out of range"
        if self.mode != GUIDED:
            return mavlink.MAV_RESULT_FAILED, "Takeoff needs GUIDED"
        if not self.armed:
            return mavlink.MAV_RESULT_FAILED, "Takeoff: not armed"
        if not self.landed:
            # as ArduCopter (Mode::do_user_takeoff): no second takeoff while flying
            return mavlink.MAV_RESULT_FAILED, "Takeoff: already flying"
        n, e = self.pos_ned[0], self.pos_ned[1]
        g = self.guid
        g.kind = "takeoff"
        g.target_ned_m = (n, e, -alt_rel_m)
        g.yaw_rad = self.att[2]
        self.ctl.reset()
        self.statustext(mavlink.MAV_SEVERITY_INFO, f"Takeoff to {alt_rel_m:.1f} m")
        return mavlink.MAV_RESULT_ACCEPTED, ""

    # --- guidance: mode → velocity setpoint ------------------------------------------------
    def _guidance(self) -> tuple[tuple[float, float, float], float | None, float]:
        g = self.guid
        p = self.params
        v_xy = min(p["WPNAV_SPEED"] / 100.0, self.cfg.v_max_mps)
        v_up = p["WPNAV_SPEED_UP"] / 100.0
        v_dn = p["WPNAV_SPEED_DN"] / 100.0
        accel = p["WPNAV_ACCEL"] / 100.0
        self.ctl.angle_max_rad = math.radians(p["ANGLE_MAX"] / 100.0)
        n, e, d = self.pos_ned
        kind = g.kind
        if kind == "idle":
            self._idle_checks()
            return (0.0, 0.0, 0.0), None, 0.0
        if kind == "takeoff":
            vel = _to_target(self.pos_ned, g.target_ned_m, v_xy, v_up, v_dn, accel)
            if abs(d - g.target_ned_m[2]) < 0.5:
                self._hold_here()
                g.target_ned_m = (g.target_ned_m[0], g.target_ned_m[1], g.target_ned_m[2])
                self.statustext(mavlink.MAV_SEVERITY_INFO, "Takeoff complete")
        elif kind in ("hold", "position"):
            vel = _to_target(self.pos_ned, g.target_ned_m, v_xy, v_up, v_dn, accel)
        elif kind == "velocity":
            timeout = p["GUID_TIMEOUT"]
            if (
                self.sim_s - g.last_setpoint_sim_s > timeout
                and self.wall_s() - g.last_setpoint_wall_s > timeout
            ):
                self._brake_hold()
                g.timed_out = True
                self.statustext(mavlink.MAV_SEVERITY_WARNING, "Guided: setpoint timeout, holding")
                vel = _to_target(self.pos_ned, g.target_ned_m, v_xy, v_up, v_dn, accel)
            else:
                vel = self._velocity_with_position(accel)
        elif kind == "rtl_climb":
            rtl_d = -max(p["RTL_ALT"] / 100.0, -d)
            vel = (0.0, 0.0, _approach(rtl_d - d, v_dn, v_up, accel))
            if abs(rtl_d - d) < 0.5:
                g.kind = "rtl_return"
                g.target_ned_m = (0.0, 0.0, rtl_d)
        elif kind == "rtl_return":
            vel = _to_target(self.pos_ned, g.target_ned_m, v_xy, v_up, v_dn, accel)
            if math.hypot(n - g.target_ned_m[0], e - g.target_ned_m[1]) < 1.0:
                g.kind = "land"
                g.target_ned_m = (0.0, 0.0, 0.0)
        else:  # land
            tn, te, _ = g.target_ned_m
            v_land = (
                p["LAND_SPEED"] / 100.0 if self.agl_m < 10.0 else max(v_dn, p["LAND_SPEED"] / 100.0)
            )
            hn, he, _ = _to_target(self.pos_ned, (tn, te, d), v_xy, v_up, v_dn, accel)
            vel = (hn, he, v_land)
            self._touchdown_check()
        vel = self._fence_limit(vel, accel)
        sp = math.hypot(vel[0], vel[1])
        if sp > self.cfg.v_max_mps:  # v_max bounds every mode's horizontal speed
            vel = (vel[0] * self.cfg.v_max_mps / sp, vel[1] * self.cfg.v_max_mps / sp, vel[2])
        return vel, g.yaw_rad, g.yaw_rate_rps

    def _velocity_with_position(self, accel: float) -> tuple[float, float, float]:
        """Velocity setpoint tracked as ArduCopter's guided velocity mode does: a position
        target advances at the commanded velocity and the position error (leashed to 2 m) is
        fed back, so holding vz = 0 holds the altitude rather than drifting."""
        g = self.guid
        dt = 1.0 / TICK_HZ
        vn, ve, vd = g.vel_ned_mps
        tn, te, td = g.target_ned_m
        tn, te, td = tn + vn * dt, te + ve * dt, td + vd * dt
        n, e, d = self.pos_ned
        leash = 2.0
        tn, te, td = (
            n + max(-leash, min(leash, tn - n)),
            e + max(-leash, min(leash, te - e)),
            d + max(-leash, min(leash, td - d)),
        )
        g.target_ned_m = (tn, te, td)
        k = 1.0
        return vn + k * (tn - n), ve + k * (te - e), vd + k * (td - d)

    def _brake_hold(self) -> None:
        """Hold where the vehicle will stop, not where it is (no overshoot-and-return)."""
        accel = self.params["WPNAV_ACCEL"] / 100.0
        vn, ve, vd = self.vel_ned
        n, e, d = self.pos_ned
        self.guid.kind = "hold"
        self.guid.target_ned_m = (n + vn * abs(vn) / (2 * accel), e + ve * abs(ve) / (2 * accel), d)
        self.guid.yaw_rad = self.att[2]
        self.guid.yaw_rate_rps = 0.0

    def _idle_checks(self) -> None:
        delay = self.params["DISARM_DELAY"]
        if self.armed and self.landed and delay > 0 and self.sim_s - self.armed_on_ground_s > delay:
            self._disarm("Auto-disarm: landed")

    def _touchdown_check(self) -> None:
        if self.agl_m < 0.15 and abs(self.vel_ned[2]) < 0.3:
            if self.touchdown_s == 0.0:
                self.touchdown_s = self.sim_s
            elif self.sim_s - self.touchdown_s > 0.5:
                self.landed = True
                self.touchdown_s = 0.0
                self._disarm("Land complete, disarming")
        else:
            self.touchdown_s = 0.0

    def _fence_limit(self, vel, accel):
        """Scale down velocity that would carry the vehicle through the fence: stop at the edge."""
        self.fence_breached = False
        if not self.params["FENCE_ENABLE"]:
            return vel
        margin = self.params["FENCE_MARGIN"]
        vn, ve, vd = vel
        n, e, d = self.pos_ned
        if self.cfg.fence is not None:
            f = self.cfg.fence
            n0, e0, _ = self.origin.to_ned_m(f.corner_lat_deg, f.corner_lon_deg, self.origin.alt_m)
            vn, b1 = _axis_limit(n, vn, n0 + margin, n0 + f.size_north_m - margin, accel)
            ve, b2 = _axis_limit(e, ve, e0 + margin, e0 + f.size_east_m - margin, accel)
            self.fence_breached = b1 or b2
        up, b3 = _axis_limit(-d, -vd, -1e9, self.params["FENCE_ALT_MAX"] - margin, accel)
        vd = -up
        if b3:
            self.fence_breached = True
        if self.fence_breached and not self._fence_reported:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, "Fence: holding at the edge")
        self._fence_reported = self.fence_breached
        return (vn, ve, vd)

    def _failsafes(self) -> None:
        if not self.armed:
            # Unpowered: landed once resting on the ground (after a forced disarm, say).
            self.landed = self.agl_m < 0.2 and abs(self.vel_ned[2]) < 0.3
            return
        if self.landed and self.agl_m > 0.3:
            self.landed = False
        if (
            self.last_gcs_sim_s is not None
            and self.params["FS_GCS_ENABLE"]
            and not self.landed
            and not self.gcs_failsafe
            and self.mode not in (RTL, LAND)
        ):
            timeout = self.params["FS_GCS_TIMEOUT"]
            if (
                self.sim_s - self.last_gcs_sim_s > timeout
                and self.wall_s() - self.last_gcs_wall_s > timeout
            ):
                action = LAND if self.params["FS_GCS_ENABLE"] == 5 else RTL
                self._set_mode(action)
                self.gcs_failsafe = True
                self.statustext(
                    mavlink.MAV_SEVERITY_CRITICAL, f"GCS Failsafe: {MODE_NAMES[action]}"
                )

    # ======================================================================================
    # Socket
    # ======================================================================================
    def poll_socket(self) -> None:
        for _ in range(256):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. ICMP port unreachable surfaced on a later recv
                continue
            self.handle_datagram(data, addr)

    def handle_datagram(self, data: bytes, addr: tuple) -> None:
        """Parse one UDP datagram (one or more frames) and act on each good message."""
        p = self.parser
        p.buf = bytearray()  # datagrams are self-contained: never join them
        p.buf_index = 0
        p.expected_length = mavlink.HEADER_LEN_V1 + 2
        try:
            msgs = p.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some corruptions even in robust mode
            self.counters.bad_frames += 1
            return
        for m in msgs:
            try:
                self._dispatch(m, addr)
            except Exception as err:  # never let one message take the vehicle down
                if DEBUG:
                    raise
                self.counters.refused += 1
                self.statustext(
                    mavlink.MAV_SEVERITY_ERROR, f"bad {m.get_type()}: {type(err).__name__}"
                )

    def _dispatch(self, m, addr: tuple) -> None:
        mtype = m.get_type()
        if mtype == "BAD_DATA" or isinstance(m, mavlink.MAVLink_unknown):
            self.counters.bad_frames += 1
            return
        self.counters.frames += 1
        src = m.get_srcSystem()
        if src == self.sysid and m.get_srcComponent() == 1:
            return  # our own echo
        target = getattr(m, "target_system", 0)
        if target not in (0, self.sysid):
            self.counters.foreign += 1
            return
        comp = getattr(m, "target_component", 0)
        if target != 0 and comp not in (0, 1) and mtype != "HEARTBEAT":
            self.counters.foreign += 1
            return
        # only a sender that talks to this vehicle becomes a peer (telemetry goes to peers)
        self._add_peer(addr)
        handler = self.handlers.get(mtype)
        if handler is not None:
            handler(m, addr)

    def _add_peer(self, addr: tuple) -> None:
        if addr not in self.peers and len(self.peers) >= MAX_PEERS:
            oldest = min(self.peers, key=self.peers.__getitem__)
            del self.peers[oldest]
        self.peers[addr] = self.wall_s()

    def _send(self, msg, addr: tuple | None = None) -> None:
        """Pack once; send to `addr`, or to every peer and --out destination."""
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        dests = [addr] if addr is not None else list(self.peers) + list(self.cfg.extra_out)
        for d in dests:
            try:
                self.sock.sendto(buf, d)
            except OSError:
                pass

    def statustext(self, severity: int, text: str) -> None:
        self._send(self.mav.statustext_encode(severity, text[:50].encode()))

    # ======================================================================================
    # Handlers
    # ======================================================================================
    def _on_heartbeat(self, m, addr) -> None:
        if (
            m.type in (mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER)
            or m.get_srcSystem() == self.params["SYSID_MYGCS"]
        ):
            self.last_gcs_sim_s = self.sim_s
            self.last_gcs_wall_s = self.wall_s()

    def _ack(self, m, addr, command: int, result: int, reason: str = "") -> None:
        self._send(
            self.mav.command_ack_encode(
                command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()
            ),
            addr,
        )
        if result != mavlink.MAV_RESULT_ACCEPTED:
            self.counters.nacks += 1
            if reason:
                self.statustext(mavlink.MAV_SEVERITY_WARNING, reason)

    def _on_command_long(self, m, addr) -> None:
        params = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
        self._command(m, addr, m.command, params, None)

    def _on_command_int(self, m, addr) -> None:
        params = (m.param1, m.param2, m.param3, m.param4, float(m.x), float(m.y), m.z)
        self._command(m, addr, m.command, params, m.frame)

    def _command(self, m, addr, cmd: int, p: tuple, frame: int | None) -> None:
        C = mavlink
        after: list = []  # messages a command asks for go out after its ACK, as the spec says
        if cmd == C.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] not in (0.0, 1.0):
                result, why = C.MAV_RESULT_DENIED, "Arm: param1 must be 0 or 1"
            else:
                result, why = self._arm(p[0] == 1.0, p[1] == FORCE_MAGIC)
        elif cmd == C.MAV_CMD_NAV_TAKEOFF:
            alt = p[6]
            if frame is not None and frame in (C.MAV_FRAME_GLOBAL, C.MAV_FRAME_GLOBAL_INT):
                alt = p[6] - self.origin.alt_m
            result, why = self._takeoff(alt)
        elif cmd == C.MAV_CMD_NAV_LAND:
            result, why = self._set_mode(LAND)
        elif cmd == C.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result, why = self._set_mode(RTL)
        elif cmd == C.MAV_CMD_DO_SET_MODE:
            if not (math.isfinite(p[0]) and math.isfinite(p[1])):
                result, why = C.MAV_RESULT_DENIED, "DO_SET_MODE: not finite"
            elif not (int(p[0]) & C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
                result, why = C.MAV_RESULT_UNSUPPORTED, "DO_SET_MODE needs a custom mode"
            else:
                result, why = self._set_mode(int(p[1]))
        elif cmd == C.MAV_CMD_SET_MESSAGE_INTERVAL:
            result, why = self._set_interval(p[0], p[1])
        elif cmd == C.MAV_CMD_GET_MESSAGE_INTERVAL:
            msgid = int(p[0]) if math.isfinite(p[0]) else -1
            interval = self.intervals_s.get(msgid)
            us = -1 if interval is None else int(interval * 1e6)
            if msgid == C.MAVLINK_MSG_ID_HEARTBEAT:
                us = 1_000_000
            after.append(self.mav.message_interval_encode(msgid & 0xFFFF, us))
            result, why = C.MAV_RESULT_ACCEPTED, ""
        elif cmd == C.MAV_CMD_REQUEST_MESSAGE:
            result, why = self._request_message(p[0], after)
        elif cmd == C.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            after.append(self._autopilot_version())
            result, why = C.MAV_RESULT_ACCEPTED, ""
        elif cmd == C.MAV_CMD_GET_HOME_POSITION:
            after.append(self._home_position())
            result, why = C.MAV_RESULT_ACCEPTED, ""
        elif cmd == C.MAV_CMD_DO_CHANGE_SPEED:
            speed = p[1]
            if not math.isfinite(speed) or not (0.2 <= speed <= self.cfg.v_max_mps):
                result, why = C.MAV_RESULT_DENIED, f"Speed {speed:g} m/s out of range"
            else:
                self.params.set("WPNAV_SPEED", speed * 100.0)
                result, why = C.MAV_RESULT_ACCEPTED, ""
        else:
            result, why = C.MAV_RESULT_UNSUPPORTED, ""
        if result == C.MAV_RESULT_DENIED:
            self.counters.refused += 1
        self._ack(m, addr, cmd, result, why)
        for msg in after:
            self._send(msg, addr)

    def _set_interval(self, msgid_f: float, interval_us: float) -> tuple[int, str]:
        if not (math.isfinite(msgid_f) and math.isfinite(interval_us)):
            return mavlink.MAV_RESULT_DENIED, "Interval: not finite"
        msgid = int(msgid_f)
        if msgid not in DEFAULT_INTERVALS_S:
            return mavlink.MAV_RESULT_UNSUPPORTED, f"Interval: message {msgid} not streamed"
        if interval_us == -1:
            self.intervals_s.pop(msgid, None)
        elif interval_us == 0:
            self.intervals_s[msgid] = DEFAULT_INTERVALS_S[msgid]
        elif interval_us >= 5000:  # at most 200 Hz
            self.intervals_s[msgid] = interval_us / 1e6
        else:
            return mavlink.MAV_RESULT_DENIED, f"Interval {interval_us:g} us out of range"
        self.next_due_s[msgid] = self.sim_s
        return mavlink.MAV_RESULT_ACCEPTED, ""

    def _request_message(self, msgid_f: float, after: list) -> tuple[int, str]:
        if not math.isfinite(msgid_f):
            return mavlink.MAV_RESULT_DENIED, ""
        msgid = int(msgid_f)
        if msgid == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            msg = self._autopilot_version()
        elif msgid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            msg = self._heartbeat()
        elif msgid in DEFAULT_INTERVALS_S:
            msg = self._telemetry_msg(msgid)
        else:
            return mavlink.MAV_RESULT_UNSUPPORTED, ""
        after.append(msg)
        return mavlink.MAV_RESULT_ACCEPTED, ""

    def _on_set_mode(self, m, addr) -> None:
        if not (m.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
            result, why = mavlink.MAV_RESULT_UNSUPPORTED, "SET_MODE needs a custom mode"
        else:
            result, why = self._set_mode(m.custom_mode)
        self._ack(m, addr, mavlink.MAV_CMD_DO_SET_MODE, result, why)

    # --- setpoints ----------------------------------------------------------------------
    def _on_setpoint_local(self, m, addr) -> None:
        pos = (m.x, m.y, m.z)
        frame = m.coordinate_frame
        if frame not in (
            mavlink.MAV_FRAME_LOCAL_NED,
            mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
            mavlink.MAV_FRAME_BODY_NED,
            mavlink.MAV_FRAME_BODY_OFFSET_NED,
            mavlink.MAV_FRAME_BODY_FRD,
        ):
            self.counters.refused += 1
            return
        self._setpoint(m, frame, pos)

    def _on_setpoint_global(self, m, addr) -> None:
        frame = m.coordinate_frame
        mask = m.type_mask
        pos = None
        if not (mask & POS_IGNORE) == POS_IGNORE:
            if frame in (mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL):
                alt = m.alt
            elif frame in (
                mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
            ):
                alt = m.alt + self.origin.alt_m
            else:
                self.counters.refused += 1
                return
            lat, lon = m.lat_int / 1e7, m.lon_int / 1e7
            if not (math.isfinite(alt) and -90 <= lat <= 90 and -180 <= lon <= 180):
                self.counters.refused += 1
                return
            pos = self.origin.to_ned_m(lat, lon, alt)
        self._setpoint(m, mavlink.MAV_FRAME_LOCAL_NED, pos if pos is not None else (0.0, 0.0, 0.0))

    def _setpoint(self, m, frame: int, pos: tuple[float, float, float]) -> None:
        mask = m.type_mask
        use_pos = (mask & POS_IGNORE) == 0
        use_vel = (mask & VEL_IGNORE) == 0
        part_pos = 0 < (mask & POS_IGNORE) < POS_IGNORE
        part_vel = 0 < (mask & VEL_IGNORE) >> 3 < 7
        if part_pos or part_vel or not (use_pos or use_vel):
            self.counters.refused += 1  # accelerations alone, or half a vector: not supported
            return
        vel = (m.vx, m.vy, m.vz)
        use_yaw = not (mask & YAW_IGNORE)
        use_yaw_rate = not (mask & YAW_RATE_IGNORE) and not use_yaw
        checks = list(pos if use_pos else ()) + list(vel if use_vel else ())
        checks += [m.yaw] if use_yaw else []
        checks += [m.yaw_rate] if use_yaw_rate else []
        if not all(math.isfinite(x) for x in checks):
            self.counters.refused += 1
            return
        if use_vel and (math.hypot(vel[0], vel[1]) > self.cfg.v_max_mps or abs(vel[2]) > 10.0):
            self.counters.refused += 1
            return
        if use_pos and max(abs(x) for x in pos) > 50_000.0:
            self.counters.refused += 1
            return
        if use_yaw_rate and abs(m.yaw_rate) > 2 * math.pi:
            self.counters.refused += 1
            return
        if self.mode != GUIDED or not self.armed or self.landed:
            # as ArduCopter: setpoints are only for a flying vehicle in GUIDED; once airborne
            # they take over a takeoff in progress
            return
        yaw = self.att[2]
        body = frame in (
            mavlink.MAV_FRAME_BODY_NED,
            mavlink.MAV_FRAME_BODY_OFFSET_NED,
            mavlink.MAV_FRAME_BODY_FRD,
        )
        cy, sy = math.cos(yaw), math.sin(yaw)
        if body:
            vel = (vel[0] * cy - vel[1] * sy, vel[0] * sy + vel[1] * cy, vel[2])
        if use_pos and frame != mavlink.MAV_FRAME_LOCAL_NED:
            n, e, d = self.pos_ned
            if body:
                pos = (pos[0] * cy - pos[1] * sy, pos[0] * sy + pos[1] * cy, pos[2])
            pos = (n + pos[0], e + pos[1], d + pos[2])
        g = self.guid
        if use_pos:
            g.kind = "position"
            g.target_ned_m = pos
        else:
            if g.kind != "velocity":
                g.target_ned_m = self.pos_ned
            g.kind = "velocity"
            g.vel_ned_mps = vel
        g.yaw_rad = (
            m.yaw
            if use_yaw
            else (None if use_yaw_rate else (g.yaw_rad if g.yaw_rad is not None else yaw))
        )
        g.yaw_rate_rps = m.yaw_rate if use_yaw_rate else 0.0
        g.last_setpoint_sim_s = self.sim_s
        g.last_setpoint_wall_s = self.wall_s()
        g.timed_out = False

    # --- parameters ---------------------------------------------------------------------
    def _param_value(self, i: int):
        p = self.params.by_index(i)
        return self.mav.param_value_encode(
            p.name.encode(), float(p.value), p.ptype, len(self.params), i
        )

    def _on_param_request_list(self, m, addr) -> None:
        # the full list is ~20 frames for one small request: at most once per
        # PARAM_LIST_PERIOD_S per sender, so spoofed requests cannot turn it into a flood
        now = self.wall_s()
        last = self._param_list_sent.get(addr)
        if last is not None and now - last < PARAM_LIST_PERIOD_S:
            self.counters.refused += 1
            return
        if len(self._param_list_sent) >= MAX_PEERS:
            self._param_list_sent.pop(min(self._param_list_sent, key=self._param_list_sent.get))
        self._param_list_sent[addr] = now
        for i in range(len(self.params)):
            self._send(self._param_value(i), addr)

    def _on_param_request_read(self, m, addr) -> None:
        name = _param_name(m.param_id)
        if m.param_index >= 0:
            if self.params.by_index(m.param_index) is None:
                self.counters.refused += 1
                return
            self._send(self._param_value(m.param_index), addr)
        elif self.params.get(name) is not None:
            self._send(self._param_value(self.params.index(name)), addr)
        else:
            self.counters.refused += 1

    def _on_param_set(self, m, addr) -> None:
        name = _param_name(m.param_id)
        ok, why = self.params.set(name, float(m.param_value))
        if not ok:
            self.counters.refused += 1
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Param: {why}")
            if self.params.get(name) is None:
                return  # unknown name: no PARAM_VALUE, as ArduPilot
        # Success or not, answer with the value now in force (ArduPilot and PX4 both do).
        msg = self._param_value(self.params.index(name))
        self._send(msg, addr)
        if ok:
            self._send(msg)

    # --- missions -----------------------------------------------------------------------
    def _on_mission_request_list(self, m, addr) -> None:
        mtype = getattr(m, "mission_type", 0)
        count = len(self.mission.items.get(mtype, []))
        self._send(
            self.mav.mission_count_encode(m.get_srcSystem(), m.get_srcComponent(), count, mtype),
            addr,
        )

    def _on_mission_request(self, m, addr) -> None:
        mtype = getattr(m, "mission_type", 0)
        items = self.mission.items.get(mtype, [])
        if not (0 <= m.seq < len(items)):
            self._send(
                self.mav.mission_ack_encode(
                    m.get_srcSystem(),
                    m.get_srcComponent(),
                    mavlink.MAV_MISSION_INVALID_SEQUENCE,
                    mtype,
                ),
                addr,
            )
            return
        it = items[m.seq]
        self._send(
            self.mav.mission_item_int_encode(
                m.get_srcSystem(),
                m.get_srcComponent(),
                m.seq,
                it.frame,
                it.command,
                0,
                it.autocontinue,
                it.param1,
                it.param2,
                it.param3,
                it.param4,
                it.x,
                it.y,
                it.z,
                mtype,
            ),
            addr,
        )

    def _on_mission_count(self, m, addr) -> None:
        mtype = getattr(m, "mission_type", 0)
        ms = self.mission
        if mtype not in ms.items:
            return self._mission_ack(m, addr, mavlink.MAV_MISSION_UNSUPPORTED, mtype)
        if m.count > 500:
            return self._mission_ack(m, addr, mavlink.MAV_MISSION_NO_SPACE, mtype)
        if m.count == 0:
            ms.items[mtype] = []
            return self._mission_ack(m, addr, mavlink.MAV_MISSION_ACCEPTED, mtype)
        ms.upload_type, ms.upload_count, ms.upload_items = mtype, m.count, []
        ms.upload_peer = (m.get_srcSystem(), m.get_srcComponent())
        self._send(
            self.mav.mission_request_int_encode(m.get_srcSystem(), m.get_srcComponent(), 0, mtype),
            addr,
        )

    def _on_mission_item(self, m, addr) -> None:
        ms = self.mission
        mtype = getattr(m, "mission_type", 0)
        src = (m.get_srcSystem(), m.get_srcComponent())
        if ms.upload_type != -1 and src != ms.upload_peer:
            # an upload belongs to the sender that started it (as ArduPilot): others' items
            # are ignored and counted, never appended
            self.counters.refused += 1
            return
        if ms.upload_type != mtype or m.seq != len(ms.upload_items):
            return self._mission_ack(m, addr, mavlink.MAV_MISSION_INVALID_SEQUENCE, mtype)
        if m.get_type() == "MISSION_ITEM":  # float lat/lon: store as the INT form
            m = _Item(
                m.frame,
                m.command,
                m.autocontinue,
                m.param1,
                m.param2,
                m.param3,
                m.param4,
                int(m.x * 1e7) if math.isfinite(m.x) else 0,
                int(m.y * 1e7) if math.isfinite(m.y) else 0,
                m.z,
            )
        ms.upload_items.append(m)
        if len(ms.upload_items) == ms.upload_count:
            ms.items[mtype] = ms.upload_items
            ms.upload_type = -1
            self._send(self.mav.mission_ack_encode(*src, mavlink.MAV_MISSION_ACCEPTED, mtype), addr)
        else:
            self._send(self.mav.mission_request_int_encode(*src, len(ms.upload_items), mtype), addr)

    def _on_mission_clear_all(self, m, addr) -> None:
        mtype = getattr(m, "mission_type", 0)
        if mtype == mavlink.MAV_MISSION_TYPE_ALL:
            for k in self.mission.items:
                self.mission.items[k] = []
        elif mtype in self.mission.items:
            self.mission.items[mtype] = []
        self._mission_ack(m, addr, mavlink.MAV_MISSION_ACCEPTED, mtype)

    def _on_mission_set_current(self, m, addr) -> None:
        if 0 <= m.seq < len(self.mission.items[0]):
            self._send(self.mav.mission_current_encode(m.seq))

    def _mission_ack(self, m, addr, result: int, mtype: int) -> None:
        self._send(
            self.mav.mission_ack_encode(m.get_srcSystem(), m.get_srcComponent(), result, mtype),
            addr,
        )

    # --- streams, time ------------------------------------------------------------------
    def _on_request_data_stream(self, m, addr) -> None:
        ids: tuple[int, ...] = ()
        if m.req_stream_id == mavlink.MAV_DATA_STREAM_ALL:
            ids = tuple(i for g in DATA_STREAMS.values() for i in g)
        else:
            ids = DATA_STREAMS.get(m.req_stream_id, ())
        for msgid in ids:
            if not m.start_stop or m.req_message_rate == 0:
                self.intervals_s.pop(msgid, None)
            else:
                self.intervals_s[msgid] = 1.0 / min(max(m.req_message_rate, 1), 50)
                self.next_due_s[msgid] = self.sim_s

    def _on_timesync(self, m, addr) -> None:
        if m.tc1 == 0:
            now_ns = int(self.sim_s * 1e9)
            self._send(self.mav.timesync_encode(now_ns, m.ts1), addr)

    # ======================================================================================
    # Telemetry
    # ======================================================================================
    def _telemetry(self) -> None:
        now = self.sim_s
        if now + 1e-9 >= self.next_heartbeat_s:
            self.next_heartbeat_s += 1.0
            self._send(self._heartbeat())
        if not self.peers and not self.cfg.extra_out:
            return
        for msgid, interval in self.intervals_s.items():
            if now + 1e-9 >= self.next_due_s.get(msgid, 0.0):
                nxt = self.next_due_s.get(msgid, 0.0) + interval
                self.next_due_s[msgid] = nxt if nxt > now else now + interval
                self._send(self._telemetry_msg(msgid))

    def _heartbeat(self):
        C = mavlink
        base = C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | C.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.mode in (GUIDED, RTL, AUTO):
            base |= C.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            base |= C.MAV_MODE_FLAG_SAFETY_ARMED
        if self.gcs_failsafe:
            status = C.MAV_STATE_CRITICAL
        elif self.armed:
            status = C.MAV_STATE_ACTIVE
        else:
            status = C.MAV_STATE_STANDBY
        return self.mav.heartbeat_encode(
            C.MAV_TYPE_QUADROTOR, C.MAV_AUTOPILOT_ARDUPILOTMEGA, base, self.mode, status, 3
        )

    def _autopilot_version(self):
        sw = (0 << 24) | (1 << 16) | (0 << 8) | mavlink.FIRMWARE_VERSION_TYPE_DEV
        return self.mav.autopilot_version_encode(
            CAPABILITIES, sw, 0, 0, 0, bytes(8), bytes(8), bytes(8), 0, 0, self.sysid, bytes(18)
        )

    def _home_position(self):
        return self.mav.home_position_encode(
            int(self.origin.lat_deg * 1e7),
            int(self.origin.lon_deg * 1e7),
            int(self.origin.alt_m * 1000),
            0.0,
            0.0,
            0.0,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            int(self.sim_s * 1e6),
        )

    def _telemetry_msg(self, msgid: int):
        C = mavlink
        mav = self.mav
        t_ms = int(self.sim_s * 1000) & 0xFFFFFFFF
        n, e, d = self.pos_ned
        vn, ve, vd = self.vel_ned
        roll, pitch, yaw = self.att
        yaw = wrap_pi(yaw)
        hdg_cdeg = int(math.degrees(yaw) * 100) % 36000
        if msgid == C.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            return mav.global_position_int_encode(
                t_ms,
                int(round(self.lat_deg * 1e7)),
                int(round(self.lon_deg * 1e7)),
                int(round((self.alt_amsl_m - GEAR_HEIGHT_M) * 1000)),
                int(round(-d * 1000)),
                _i16(vn * 100),
                _i16(ve * 100),
                _i16(vd * 100),
                hdg_cdeg,
            )
        if msgid == C.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return mav.local_position_ned_encode(t_ms, n, e, d, vn, ve, vd)
        if msgid == C.MAVLINK_MSG_ID_ATTITUDE:
            p, q, r = self.rates
            return mav.attitude_encode(t_ms, roll, pitch, yaw, p, q, r)
        if msgid == C.MAVLINK_MSG_ID_VFR_HUD:
            gs = math.hypot(vn, ve)
            return mav.vfr_hud_encode(
                gs,
                gs,
                int(math.degrees(yaw)) % 360,
                int(self.ctl.throttle * 100) if self.armed else 0,
                self.alt_amsl_m - GEAR_HEIGHT_M,
                -vd,
            )
        if msgid == C.MAVLINK_MSG_ID_GPS_RAW_INT:
            gs = math.hypot(vn, ve)
            cog = int(math.degrees(math.atan2(ve, vn)) * 100) % 36000 if gs > 0.2 else 0
            return mav.gps_raw_int_encode(
                int(self.sim_s * 1e6),
                C.GPS_FIX_TYPE_3D_FIX,
                int(round(self.lat_deg * 1e7)),
                int(round(self.lon_deg * 1e7)),
                int(round((self.alt_amsl_m - GEAR_HEIGHT_M) * 1000)),
                80,
                120,
                min(int(gs * 100), 65534),
                cog,
                14,
            )
        if msgid == C.MAVLINK_MSG_ID_SYS_STATUS:
            return self._sys_status()
        if msgid == C.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            if self.landed:
                ls = C.MAV_LANDED_STATE_ON_GROUND
            elif self.guid.kind == "takeoff":
                ls = C.MAV_LANDED_STATE_TAKEOFF
            elif self.guid.kind == "land":
                ls = C.MAV_LANDED_STATE_LANDING
            else:
                ls = C.MAV_LANDED_STATE_IN_AIR
            return mav.extended_sys_state_encode(C.MAV_VTOL_STATE_UNDEFINED, ls)
        if msgid == C.MAVLINK_MSG_ID_HOME_POSITION:
            return self._home_position()
        if msgid == C.MAVLINK_MSG_ID_BATTERY_STATUS:
            v, cur, rem = self._battery()
            cells = [min(int(v * 1000), 65534)] + [65535] * 9
            return mav.battery_status_encode(
                0,
                C.MAV_BATTERY_FUNCTION_ALL,
                C.MAV_BATTERY_TYPE_LIPO,
                32767,
                cells,
                int(cur * 100),
                int(self.consumed_mah),
                int(self.consumed_mah * 3.6 * 14.8 / 100),
                rem,
            )
        if msgid == C.MAVLINK_MSG_ID_SYSTEM_TIME:
            return mav.system_time_encode(int((self.start_unix_s + self.sim_s) * 1e6), t_ms)
        raise KeyError(msgid)

    def _battery(self) -> tuple[float, float, int]:
        cap = self.params["BATT_CAPACITY"]
        frac = max(0.0, 1.0 - self.consumed_mah / cap)
        cur = self.airframe.current_a() if self.armed else 0.3
        volts = 13.2 + 3.6 * frac - 0.01 * cur
        return volts, cur, int(round(frac * 100))

    def _sys_status(self):
        c = self.counters
        now = time.monotonic()
        w0, b0 = self.load_window
        if now - w0 >= 1.0:
            self.load_permille = min(1000, int(1000 * (self.busy_s - b0) / (now - w0)))
            self.load_window = (now, self.busy_s)
        health = SENSORS | GEOFENCE
        if self.fence_breached:
            health &= ~GEOFENCE
        prearm_ok = self.mode in ARMABLE_MODES and self.landed
        if prearm_ok or self.armed:
            health |= PREARM
        v, cur, rem = self._battery()
        total = c.frames + c.bad_frames
        drop = int(10000 * c.bad_frames / total) if total else 0
        return self.mav.sys_status_encode(
            SENSORS | GEOFENCE | PREARM,
            SENSORS | GEOFENCE | PREARM,
            health,
            self.load_permille,
            int(v * 1000),
            int(cur * 100),
            rem,
            min(drop, 10000),
            min(c.bad_frames, 65535),
            min(c.refused, 65535),
            min(c.foreign, 65535),
            min(c.nacks, 65535),
            0,
        )


# --- helpers ----------------------------------------------------------------------------
class _Item:
    """A MISSION_ITEM converted to MISSION_ITEM_INT fields."""

    def __init__(self, frame, command, autocontinue, p1, p2, p3, p4, x, y, z):
        self.frame, self.command, self.autocontinue = frame, command, autocontinue
        self.param1, self.param2, self.param3, self.param4 = p1, p2, p3, p4
        self.x, self.y, self.z = x, y, z


def _i16(x: float) -> int:
    return max(-32768, min(32767, int(round(x))))


def _param_name(pid) -> str:
    if isinstance(pid, bytes):
        pid = pid.decode("ascii", errors="replace")
    return str(pid).rstrip("\x00")


def _approach(err_m: float, v_pos: float, v_neg: float, accel: float, kp: float = 1.0) -> float:
    """Speed toward a target `err_m` away on one axis: P near it, sqrt-braking profile, capped."""
    mag = abs(err_m)
    v = min(kp * mag, math.sqrt(2.0 * accel * mag))
    return min(v, v_pos) if err_m > 0 else -min(v, v_neg)


def _to_target(pos, target, v_xy, v_up, v_dn, accel):
    """NED velocity toward `target`: horizontal along the line, vertical on its own axis."""
    dn, de = target[0] - pos[0], target[1] - pos[1]
    dist = math.hypot(dn, de)
    if dist > 1e-6:
        s = min(dist, math.sqrt(2.0 * accel * dist), v_xy)
        vn, ve = dn / dist * s, de / dist * s
    else:
        vn = ve = 0.0
    vd = _approach(target[2] - pos[2], v_dn, v_up, accel)
    return vn, ve, vd


def _axis_limit(x: float, v: float, lo: float, hi: float, accel: float) -> tuple[float, bool]:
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
