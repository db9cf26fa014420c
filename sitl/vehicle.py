"""One simulated vehicle: JSBSim F450 + cascaded controller + MAVLink 2 autopilot endpoint.

This module wires the parts and runs the tick loop; each part owns one job:
`link` (socket, peers, parsing, counters), `flight` (modes, arming, guidance, failsafes via
`modes` and `failsafe`), `telemetry` (what is sent when), `mavlink.*` (commands, setpoints,
parameters, missions, the mode encoding) and `state` (one immutable state per tick).

The vehicle speaks ArduCopter's dialect of common.xml: HEARTBEAT with MAV_AUTOPILOT_ARDUPILOTMEGA
and ArduCopter custom modes, COMMAND_LONG/INT with COMMAND_ACK, SET_MODE, telemetry streams with
adjustable intervals, SET_POSITION_TARGET_LOCAL_NED / GLOBAL_INT, the parameter and mission
protocols, and the GUIDED-timeout, GCS-lost and fence failsafes. With `autopilot="px4"` it poses
as PX4 instead: PX4's mode encoding (`mavlink.autopilots.PX4`) and mode rules (`px4.Px4Flight`:
OFFBOARD, the offboard-loss failsafe, AUTO.TAKEOFF) on the same guidance and physics.

It listens on one UDP port and answers whoever sends to it (as ArduPilot SITL's `udpin`), so a
client connects with `udpout:127.0.0.1:<port>` and sends first (any message; a GCS heartbeat is
usual).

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
import signal
import socket
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

from sitl import clock as clocks
from sitl.airframe import Airframe, AirframeConfig
from sitl.clock import LockstepClock, WallClock
from sitl.config import LOCKSTEP_QUANTUM_S, TICK_HZ, Fence, VehicleConfig
from sitl.control import ControlConfig, Controller
from sitl.flight import Flight
from sitl.geo import GeoOrigin
from sitl.link import MAX_PEERS, Counters
from sitl.link import Link as _Link
from sitl.mavlink import Refused
from sitl.mavlink.autopilots import AUTOPILOTS
from sitl.mavlink.messages import handlers
from sitl.mavlink.missions import Missions
from sitl.mavlink.params import ParamProtocol
from sitl.modes import Mode, Now
from sitl.outbox import Outbox
from sitl.params import ParamTable, default_params
from sitl.px4 import Px4Flight
from sitl.signing import LinkSigning
from sitl.state import VehicleState
from sitl.telemetry import LoadMeter, Snapshot, Telemetry

__all__ = [
    "ALT_HOLD",
    "AUTO",
    "BRAKE",
    "Counters",
    "DEBUG",
    "Fence",
    "GUIDED",
    "LAND",
    "LOCKSTEP_QUANTUM_S",
    "LOITER",
    "MAX_PEERS",
    "RTL",
    "STABILIZE",
    "TICK_HZ",
    "Vehicle",
    "VehicleConfig",
]

STABILIZE, ALT_HOLD, AUTO, GUIDED = Mode.STABILIZE, Mode.ALT_HOLD, Mode.AUTO, Mode.GUIDED
LOITER, RTL, LAND, BRAKE = Mode.LOITER, Mode.RTL, Mode.LAND, Mode.BRAKE

FLIGHT_RULES: dict[str, type[Flight]] = {"ardupilot": Flight, "px4": Px4Flight}
"""Autopilot name → the flight state machine with its mode rules."""

DEBUG = False
"""Tests set this to re-raise handler errors instead of counting them."""


class Vehicle:
    """The autopilot. `run()` is the process's main loop; `tick()` and `handle_datagram()` are
    testable."""

    def __init__(
        self,
        config: VehicleConfig,
        sock: socket.socket | None = None,
        wall_s: Callable[[], float] = clocks.wall_s,
        unix_s: Callable[[], float] = clocks.unix_s,
    ) -> None:
        """`wall_s` is the wall clock the link timeouts and the load figure read, `unix_s` the
        one SYSTEM_TIME reads (passed in so tests can drive them); the sim clock is the
        airframe's."""
        self.cfg = config
        self.wall_s = wall_s
        self.sysid = config.sysid
        self.modes = AUTOPILOTS[config.autopilot]
        """The mode encoding on the wire (`sitl.mavlink.autopilots.AUTOPILOTS`)."""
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
        lockstep = config.lockstep_file
        sim_speedup = config.speedup if not lockstep else 0.0  # SIM_SPEEDUP 0: lockstep
        params = default_params(
            self.sysid, sim_speedup, config.v_max_mps, config.autopilot, config.params
        )
        self.params = ParamTable(params)
        if lockstep:
            self.clock: WallClock | LockstepClock = LockstepClock(
                lockstep, config.lockstep_index, LOCKSTEP_QUANTUM_S
            )
        else:
            self.clock = WallClock(config.speedup)
        if sock is None:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.bind((config.bind_host, config.port))
        signing = LinkSigning(config.signing_key, unix_s)
        self.link = _Link(sock, self.sysid, config.extra_out, wall_s, signing)
        if config.tcp_port is not None:
            self.link.listen_tcp(config.bind_host, config.tcp_port)
        self.counters = self.link.counters
        self.out = Outbox()
        self.sim_s = 0.0
        self.ticks = 0
        self.start_unix_s = unix_s()
        self.running = True
        self.consumed_mah = 0.0
        streams = config.stream_all or config.autopilot == "px4"  # PX4 streams by default
        self.telemetry = Telemetry(LoadMeter(wall_s()), stream_all=streams)
        self.param_protocol = ParamProtocol(self.params, self.out, MAX_PEERS)
        self.missions = Missions(self.out)
        state = VehicleState.read(self.airframe, self.origin)
        rules = FLIGHT_RULES[config.autopilot]
        self.flight = rules(config, self.params, self.ctl, self.origin, self.out, state)
        self.handlers = handlers(self)

    # --- what tests and handlers read ------------------------------------------------------
    armed = property(lambda self: self.flight.armed)
    landed = property(lambda self: self.flight.landed)
    mode = property(lambda self: self.flight.mode)
    guid = property(lambda self: self.flight.guid)
    gcs_failsafe = property(lambda self: self.flight.gcs.active)
    fence_breached = property(lambda self: self.flight.fence.breached)
    state = property(lambda self: self.flight.state)
    pos_ned = property(lambda self: self.flight.state.pos_ned)
    vel_ned = property(lambda self: self.flight.state.vel_ned)
    att = property(lambda self: self.flight.state.att)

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
                t0 = self.wall_s()
                # input first: whatever was sent before the clock moved on is flown from the
                # next tick, however the wall-clock race between the two went (so a lockstep
                # run is the same run under any load)
                self.link.poll(self.handle_datagram)
                allowed = clock.allowed_s(self.sim_s)
                done = 0
                while self.sim_s + tick_s <= allowed + 1e-9 and done < 10:
                    self.tick(steps_per_tick)
                    done += 1
                    clock.publish(self.sim_s)
                self.telemetry.load.busy_s += self.wall_s() - t0
                if done == 0:
                    wait = clock.wall_wait_s(self.sim_s, self.sim_s + tick_s)
                    if wait > 0:
                        self.link.wait(wait)
        finally:
            clock.close()
            self.link.close()

    def stop(self, *_args) -> None:
        self.running = False

    def install_signal_handlers(self) -> None:
        signal.signal(signal.SIGTERM, self.stop)
        signal.signal(signal.SIGINT, self.stop)

    # ======================================================================================
    # One 50 Hz tick: state → failsafes → guidance → velocity loop → physics → telemetry
    # ======================================================================================
    def tick(self, steps: int) -> None:
        f, af, ctl = self.flight, self.airframe, self.ctl
        f.state = s = VehicleState.read(af, self.origin)
        now = Now(self.sim_s, self.wall_s())
        f.failsafes(now)
        vel_sp, yaw_sp, yaw_rate_sp = f.guidance(now)
        self.link.flush(self.out)
        motors_on = f.motors_on
        if motors_on:
            roll, pitch, yaw = s.att
            ctl.velocity(vel_sp, s.vel_ned, yaw, yaw_sp, yaw_rate_sp, roll, pitch)
        idle = 0.08 if f.armed else 0.0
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

    def _telemetry(self) -> None:
        tm = self.telemetry
        if tm.heartbeat_due(self.sim_s):
            self.link.send(tm.encode(mavlink.MAVLINK_MSG_ID_HEARTBEAT, self.snapshot(), 0.0))
        if not self.link.listened_to:
            return
        snap = None
        ready = self.flight.ready(self.sim_s)
        for msgid in tm.due(self.sim_s):
            if msgid == mavlink.MAVLINK_MSG_ID_HOME_POSITION and not ready:
                continue  # no home yet
            snap = snap or self.snapshot()
            self.link.send(tm.encode(msgid, snap, self.wall_s()))

    def snapshot(self) -> Snapshot:
        f = self.flight
        return Snapshot(
            sysid=self.sysid,
            sim_s=self.sim_s,
            start_unix_s=self.start_unix_s,
            state=f.state,
            origin=self.origin,
            modes=self.modes,
            mode=f.mode,
            kind=f.guid.kind,
            armed=f.armed,
            landed=f.landed,
            gcs_failsafe=f.gcs.active,
            fence_breached=f.fence.breached,
            throttle=self.ctl.throttle,
            current_a=self.airframe.current_a() if f.armed else 0.3,
            consumed_mah=self.consumed_mah,
            batt_capacity_mah=self.params["BATT_CAPACITY"],
            counters=self.counters,
            load_permille=self.telemetry.load.permille,
            ready=f.ready(self.sim_s),
        )

    # ======================================================================================
    # Input
    # ======================================================================================
    def handle_datagram(self, data: bytes, addr: tuple) -> None:
        """Parse one UDP datagram (one or more frames, or a TCP client's next bytes) and act
        on each good message."""
        for m in self.link.parse(data, addr):
            try:
                if self.link.accept(m, addr):
                    handler = self.handlers.get(m.get_type())
                    if handler is not None:
                        handler(m, addr)
            except Refused as r:
                self.counters.refused += 1
                if r.text:
                    self.out.text(mavlink.MAV_SEVERITY_WARNING, r.text)
            except Exception as err:  # never let one message take the vehicle down
                if DEBUG:
                    raise
                self.counters.refused += 1
                self.out.text(
                    mavlink.MAV_SEVERITY_ERROR, f"bad {m.get_type()}: {type(err).__name__}"
                )
            finally:
                self.link.flush(self.out)

    def statustext(self, severity: int, text: str) -> None:
        self.out.text(severity, text)
        self.link.flush(self.out)

    # --- direct calls (in-process tests) ----------------------------------------------------
    def _set_mode(self, mode: Mode) -> tuple[int, str]:
        return self._flushed(self.flight.set_mode(mode))

    def _arm(self, arm: bool, force: bool) -> tuple[int, str]:
        return self._flushed(self.flight.arm(arm, force, self.sim_s))

    def _takeoff(self, alt_rel_m: float) -> tuple[int, str]:
        return self._flushed(self.flight.takeoff(alt_rel_m))

    def _flushed(self, result):
        self.link.flush(self.out)
        return result
