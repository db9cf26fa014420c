"""`skyfleet fly`: one agent on one MAVLink autopilot — the numpy actor flying a vehicle.

This module owns the command and its flight: connect to the autopilot (its encoding —
ArduPilot GUIDED or PX4 OFFBOARD — from its HEARTBEAT, `MavlinkFleet`), take off from the ground
or take over a vehicle in the air, one actor decision per slot on an observation built from
telemetry, the decided velocity streamed at ≥ 10 Hz by `MavlinkFleet.tick`, the fault rules, and
the landing at the end. Its parts are testable on their own:

- `VehicleClock`: the agent's time — the vehicle's own clock (time_boot_ms), interpolated;
- `FaultMonitor` (pure): lost link, lost mesh and bad actor output → FLY, HOLD or LAND;
- `OwnObservation`: own features from telemetry (no neighbours, no tasks), `check_controls`;
- `MeshWatch`: whether SKY_BEACONs still arrive on ``--mesh``.

numpy only: nothing on this path imports torch (a test checks it).
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import socket
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from skyfleet.commands import (
    add_options,
    gcs_sysid_from_args,
    number,
    scenario_from_args,
    vehicle_key_from_args,
)
from skyfleet.errors import UsageError

FLY, HOLD, LAND = "fly", "hold", "land"
LINK_TIMEOUT_S = 1.0
"""No telemetry for this long, on the vehicle's clock and on the wall clock both, is a lost
link (both, as the vehicles' own link timeouts: an accelerated vehicle is not declared lost by a
stall shorter than a wall second)."""
LINK_GIVE_UP_WALL_S = 30.0
"""A link lost this long (wall) is not waited for any more: land blind."""
MESH_SLOTS = 3
"""No beacon for this many slots is a lost mesh."""
BAD_OUTPUT_LIMIT = 3
"""Consecutive bad actor outputs after which the flight ends (each one holds its slot)."""
HOLDOVER_S = 0.25
"""A vehicle unheard for longer than this (its time, extrapolated) is silent: the agent's clock
runs on without it (`VehicleClock`)."""
RATE_WINDOW_S = 0.5
"""Wall seconds of reports over which the vehicle's clock rate is measured."""
HOLD_BEFORE_LAND_S = 1.0
WAIT_S = 0.002


# ========================================================================================= clock
class VehicleClock:
    """The agent's clock: the vehicle's own (``source()``: time_boot_ms of its last report, s;
    NaN before one), interpolated between reports at the measured vehicle/wall rate, never
    backwards. When the vehicle goes silent for more than `HOLDOVER_S` of its time the clock
    runs on at that rate (the setpoint stream and the fault rules keep their schedule), and
    when it is heard again the clock carries on from where it got to: from then on it reads the
    vehicle's time plus the silence. Before any report it reads 0."""

    def __init__(self, wall: Callable[[], float] = time.monotonic) -> None:
        self.wall = wall
        self.source: Callable[[], float] = lambda: math.nan
        self.rate = 1.0
        """Vehicle seconds per wall second (measured over `RATE_WINDOW_S`; 1 until then)."""
        self.offset_s = 0.0
        """The silences so far beyond `HOLDOVER_S`: how far the clock is ahead of the vehicle."""
        self._vt = math.nan
        self._vt_wall = 0.0
        self._anchor: tuple[float, float] | None = None
        self._silent = False
        self._last = 0.0

    def now(self) -> float:
        wall, vt = self.wall(), self.source()
        if math.isfinite(vt) and vt != self._vt:
            self._observe(vt, wall)
        if math.isfinite(self._vt):
            ahead = self.rate * max(wall - self._vt_wall, 0.0)
            self._silent = self._silent or ahead > HOLDOVER_S
            self._last = max(self._last, self._vt + self.offset_s + ahead)
        return self._last

    def _observe(self, vt: float, wall: float) -> None:
        if self._silent:  # heard again: carry on from where the clock got to
            self.offset_s += max(0.0, self._last - (vt + self.offset_s))
            self._silent = False
            self._anchor = (vt, wall)  # the silence says nothing about the rate
        self._vt, self._vt_wall = vt, wall
        if self._anchor is None:
            self._anchor = (vt, wall)
        elif wall - self._anchor[1] >= RATE_WINDOW_S:
            rate = (vt - self._anchor[0]) / (wall - self._anchor[1])
            self.rate = min(max(rate, 0.01), 1000.0)
            self._anchor = (vt, wall)


# ======================================================================================== faults
@dataclass
class FaultMonitor:
    """The fault rules, as a state machine fed what happened; `action()` says what to do.

    - lost link (telemetry silent > `link_timeout_s` on both clocks): HOLD while it lasts —
      nothing new is decided, the velocity is zero at once — then LAND once it returns (or
      after `give_up_wall_s` without it);
    - bad actor output: HOLD for that slot; `bad_limit` in a row: LAND;
    - lost mesh (no beacon for `mesh_timeout_s`, when a mesh is watched): LAND;
    - the vehicle taken over (it left the guided mode, `flight.mavlink_fleet.ModeWatch`): HOLD
      while it may still come back, LAND once the watch gives it up (or at once if it disarmed).
    """

    link_timeout_s: float = LINK_TIMEOUT_S
    mesh_timeout_s: float | None = None
    bad_limit: int = BAD_OUTPUT_LIMIT
    give_up_wall_s: float = LINK_GIVE_UP_WALL_S
    faults: list[dict[str, Any]] = field(default_factory=list)
    link_lost: bool = False
    link_returned: bool = False
    gave_up: bool = False
    mesh_lost: bool = False
    bad_run: int = 0
    vehicle_held: bool = False
    vehicle_lost: bool = False

    def link(self, silent_wall_s: float, rate: float, at_s: float) -> None:
        """Telemetry has been silent ``silent_wall_s`` wall s; the vehicle runs ``rate``
        vehicle s per wall s."""
        lost = silent_wall_s > self.link_timeout_s * max(1.0, 1.0 / max(rate, 1e-9))
        if lost and not self.link_lost:
            self._fault("lost_link", at_s)
        if not lost and self.link_lost:
            self.link_returned = True
        self.link_lost = lost
        self.gave_up = self.gave_up or (lost and silent_wall_s > self.give_up_wall_s)

    def mesh(self, silent_s: float, at_s: float) -> None:
        """No beacon for ``silent_s`` of the agent's time."""
        if self.mesh_timeout_s is not None and silent_s > self.mesh_timeout_s:
            if not self.mesh_lost:
                self._fault("lost_mesh", at_s)
            self.mesh_lost = True

    def vehicle(
        self, held: bool, lost: bool, new_faults: list[dict[str, Any]], at_s: float
    ) -> None:
        """The take-over watch's verdict on the vehicle, and the faults it noticed since."""
        for f in new_faults:
            self._fault(str(f["kind"]), at_s, f"mode {f['mode']}" if "mode" in f else None)
        self.vehicle_held, self.vehicle_lost = held, lost

    def output(self, problem: str | None, at_s: float) -> None:
        """One decision's output: None if usable, else what is wrong with it."""
        if problem is None:
            self.bad_run = 0
            return
        self.bad_run += 1
        self._fault("bad_output", at_s, problem)

    def action(self) -> str:
        if self.gave_up or self.vehicle_lost:
            return LAND
        if self.link_lost or self.vehicle_held:
            return HOLD
        if self.link_returned or self.mesh_lost or self.bad_run >= self.bad_limit:
            return LAND
        return HOLD if self.bad_run else FLY

    def _fault(self, kind: str, at_s: float, detail: str | None = None) -> None:
        entry: dict[str, Any] = {"kind": kind, "at_s": round(float(at_s), 3)}
        if detail:
            entry["detail"] = detail
        self.faults.append(entry)


# =================================================================================== observation
def check_controls(u: np.ndarray) -> str | None:
    """What is wrong with the actor's raw continuous output u (∈ [−1, 1]^4), None if nothing."""
    u = np.asarray(u, dtype=float)
    if not np.all(np.isfinite(u)):
        return "non-finite output"
    if np.abs(u).max(initial=0.0) > 1.0 + 1e-6:
        return f"output outside [-1, 1] (max |u| {np.abs(u).max():.3g})"
    return None


class OwnObservation:
    """One agent's observation from its vehicle's telemetry, through the fast path's own
    `lacnet.observe.observe`: own position, height and velocity; the CPU of the scenario's
    aircraft `agent` (its hardware draw, `lacnet.world.Hardware`); no backlog, no tasks and no
    neighbours (their slots masked out) — nothing is computed or offloaded here."""

    def __init__(self, sc: Any, k: int, agent: int = 0) -> None:
        from skyfleet.lacnet.observe import ObsLayout, Scales, batch_summary
        from skyfleet.lacnet.world import Hardware

        self.sc, self.k = sc, k
        self.layout = ObsLayout(k)
        self.scales = Scales.for_scenario(sc)
        cpu = Hardware.draw(sc, sc.seed).cpu_max_hz
        self.cpu_hz = float(cpu[min(agent, cpu.size - 1)])
        self.reputation = sc.trust.r_init if sc.trust.enabled else 0.0
        none = np.zeros(0)
        self.batch = batch_summary(
            np.zeros(0, dtype=np.int64), none, none, none, none, 1, sc.tasks.deadline_max_s
        )
        self.mask = np.zeros(k + 1, dtype=np.int8)
        self.mask[0] = 1  # compute locally: the only target without a mesh
        self.dim = self.layout.dim

    def build(self, pos_enu_m: np.ndarray, alt_rel_m: float, vel_enu_mps: np.ndarray):
        from skyfleet.lacnet.observe import observe, table_for_one

        pos = np.array([pos_enu_m[0], pos_enu_m[1], alt_rel_m], dtype=np.float64)
        table = table_for_one(
            self.k,
            np.nan_to_num(pos),
            np.nan_to_num(np.asarray(vel_enu_mps, dtype=np.float64)),
            self.cpu_hz,
            0.0,
            self.cpu_hz,
            self.reputation,
            self.batch,
            [],
        )
        obs, _ = observe(self.layout, self.scales, table)
        return obs[0]


# ========================================================================================== mesh
class MeshWatch:
    """A UDP socket bound on the ``--mesh`` address; `poll(now)` notes when a SKY_BEACON
    (skyfleet dialect, any sender) last arrived."""

    def __init__(self, url: str) -> None:
        from skyfleet.comms import dialect
        from skyfleet.flight.mavlink_fleet import parse_address

        host, port = parse_address(url.removeprefix("udpin:"))
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((host, port))
        except OSError as err:
            self.sock.close()
            raise UsageError(f"--mesh = {url!r}: cannot listen there ({err.strerror})") from None
        self.sock.setblocking(False)
        self.parser = dialect.load().MAVLink(None)
        self.parser.robust_parsing = True
        self.last_s: float | None = None
        self.beacons = 0

    def poll(self, now_s: float) -> None:
        while True:
            try:
                data, _ = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue
            self.parser.buf, self.parser.buf_index = bytearray(), 0
            try:
                msgs = self.parser.parse_buffer(data) or []
            except Exception:  # noqa: BLE001 - garbage on the mesh is not a beacon
                msgs = []
            if any(m.get_type() == "SKY_BEACON" for m in msgs):
                self.beacons += 1
                self.last_s = now_s

    def close(self) -> None:
        self.sock.close()


# ======================================================================================= signals
class StopRequest:
    """SIGINT / SIGTERM ask the flight to end (hold and land); a second one aborts at once."""

    def __init__(self) -> None:
        self.requested = False
        self._old: dict[int, Any] = {}

    def __enter__(self) -> StopRequest:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)

    def _handle(self, signum: int, frame: object) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        print("fly: stop requested: holding, then landing", file=sys.stderr)


# ======================================================================================== flight
def progress(text: str) -> None:
    print(f"fly: {text}", file=sys.stderr, flush=True)


class Flight:
    """One flight: the fleet of one, the clock, the actor and the fault rules."""

    def __init__(
        self,
        fleet: Any,
        clock: VehicleClock,
        actor: Any,
        obs: OwnObservation,
        sc: Any,
        agent: int,
        mesh: MeshWatch | None,
    ) -> None:
        self.fleet, self.clock, self.actor, self.obs = fleet, clock, actor, obs
        self.sc, self.agent, self.mesh = sc, agent, mesh
        self.decoding = replace(actor.decoding, v_max_mps=float(sc.flight.v_max_mps))
        self.station_xy: np.ndarray | None = None
        """Where the first decision found the vehicle: the centre of an orbit policy's circles."""
        mesh_timeout = MESH_SLOTS * sc.sim.slot_s if mesh is not None else None
        self.monitor = FaultMonitor(mesh_timeout_s=mesh_timeout)
        self.decisions = 0
        self.max_speed_mps = 0.0
        self.end = "done"
        self.t0 = 0.0

    def run(self, duration_s: float, stop: StopRequest) -> float:
        """Fly actor decisions for ``duration_s`` of the vehicle's time or until a fault or a
        stop ends it; returns the time flown."""
        f, clock, mon = self.fleet, self.clock, self.monitor
        slot_s = float(self.sc.sim.slot_s)
        self.t0 = clock.now()
        next_slot, heard_wall, braked, seen = self.t0, time.monotonic(), False, 0
        if self.mesh is not None:
            self.mesh.last_s = self.t0
        while True:
            if f.poll():
                heard_wall = time.monotonic()
            now = clock.now()
            at = now - self.t0
            mon.link(time.monotonic() - heard_wall, clock.rate, at)
            w = f.watch
            mon.vehicle(bool(w.held[0]), bool(w.given_up[0]), w.faults[seen:], at)
            seen = len(w.faults)
            if self.mesh is not None:
                self.mesh.poll(now)
                mon.mesh(now - (self.mesh.last_s or self.t0), at)
            act = mon.action()
            if act != FLY and not braked:
                f.brake()  # zero at once: never fly on the last velocity
                progress(f"t={at:.1f} s: {mon.faults[-1]['kind'] if mon.faults else act}: hold")
            braked = act != FLY
            if stop.requested or act == LAND:
                self.end = "interrupted" if stop.requested else "fault"
                return at
            if not mon.link_lost:
                speed = float(np.hypot(*f.vel_enu_mps[0, :2]))
                self.max_speed_mps = max(self.max_speed_mps, float(np.nan_to_num(speed)))
                if now >= next_slot - 1e-6:
                    if at >= duration_s - 1e-6:
                        return at
                    self.decide(at)
                    next_slot += slot_s
            f.tick()
            f.link.wait(WAIT_S)

    def decide(self, at_s: float) -> None:
        """One actor decision on the current telemetry: command its velocity, or (a bad
        output) command nothing — the loop holds."""
        from skyfleet.brain.export import decode_controls

        s = self.fleet.state
        obs = self.obs.build(s.pos_enu_m[0], float(s.alt_rel_m[0]), s.vel_enu_mps[0])
        _, u = self.actor.forward(obs[None, :], self.obs.mask[None, :], np.array([self.agent]))
        problem = check_controls(u[0])
        self.monitor.output(problem, at_s)
        if problem is not None:
            return
        from skyfleet.flight.guidance import velocity_command

        pos_xy = np.asarray(s.pos_enu_m[0][:2], float)
        if self.station_xy is None:
            self.station_xy = pos_xy.copy()
        dec = self.decoding
        action = decode_controls(u[0], obs, dec)[:2]
        v = velocity_command(dec.trajectory, action, pos_xy, self.station_xy, dec.v_max_mps)
        self.fleet.command([[float(v[0]), float(v[1]), 0.0]])
        self.decisions += 1
        progress(f"t={at_s:.1f} s: decision {self.decisions}: v = ({v[0]:.2f}, {v[1]:.2f}) m/s")

    def finish(self, timeout_s: float) -> tuple[bool, float | None]:
        """Hold, land, wait until landed and disarmed (bounded); (landed, landing time)."""
        from skyfleet.flight.mavlink_fleet import FleetError

        f = self.fleet
        f.brake()
        try:
            if not self.monitor.gave_up:
                f.run_for(HOLD_BEFORE_LAND_S)
            progress("landing")
            t_land = self.clock.now()
            f.land(timeout_s=10.0)
            f.wait_landed(timeout_s=timeout_s)
        except FleetError as err:
            progress(f"landing not confirmed: {err}")
            return False, None
        return True, self.clock.now() - t_land


# ========================================================================================== CLI
def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--connect",
        required=True,
        metavar="URL",
        help="the autopilot: udpout:HOST:PORT or HOST:PORT (sent to first), udpin:HOST:PORT "
        "(listen: the autopilot sends first), tcp:HOST:PORT, serial:DEVICE[:BAUD]",
    )
    add_options(p, "policy", policy={"required": True, "help": "an actor .npz or 'bundled'"})
    add_options(p, "scenario", "set")
    p.add_argument(
        "--duration",
        metavar="S",
        help="seconds of actor decisions, vehicle time (default: one episode, slots x slot_s)",
    )
    p.add_argument(
        "--altitude",
        metavar="M",
        help="take-off height above home when on the ground (default: flight.altitude_min_m)",
    )
    p.add_argument("--agent", metavar="I", default="0", help="the actor's agent index (default 0)")
    p.add_argument(
        "--mesh",
        metavar="URL",
        help="HOST:PORT to hear the swarm's beacons on; none for 3 slots is a fault (default: "
        "no mesh: no neighbours, no tasks, no mesh checks)",
    )
    add_options(p, "vehicle-key", "gcs-sysid")
    p.add_argument(
        "--landing-timeout",
        metavar="S",
        default="180",
        help="wall seconds to wait for landed and disarmed (default 180)",
    )
    add_options(p, "json")


def _number(flag: str, text: str | None, default: float, low: float, high: float) -> float:
    v = number(flag, text, low, high)
    return default if v is None else v


def _policy(path: str, agent_text: str, sc: Any) -> tuple[Any, int]:
    """The numpy actor (never torch: only 'bundled' or an .npz) and the agent index."""
    k = sc.comms.neighbor_slots
    from skyfleet.brain.policy import load_policy

    if path != "bundled" and not path.endswith(".npz"):
        raise UsageError(f"--policy = {path!r}: expected an exported actor .npz or 'bundled'")
    actor = load_policy(path)
    from skyfleet.lacnet.observe import ObsLayout

    want = ObsLayout(actor.n_targets - 1).dim
    if actor.obs_dim != want or actor.n_targets - 1 != k:
        raise UsageError(
            f"--policy: observation {actor.obs_dim} for {actor.n_targets - 1} neighbour slots "
            f"does not match the scenario's ({ObsLayout(k).dim} for {k} slots)"
        )
    _check_trajectory(actor, sc)
    return actor, _agent_of(actor, agent_text)


def _check_trajectory(actor: Any, sc: Any) -> None:
    """The scenario's flight.trajectory must be the actor's own: its outputs mean (speed,
    radius) under "orbit" and (v_x, v_y) under "velocity"."""
    mine = actor.decoding.trajectory
    if sc.flight.trajectory != mine:
        raise UsageError(
            f"flight.trajectory = {sc.flight.trajectory!r}: the actor was trained with "
            f"{mine!r} (give --set 'flight.trajectory=\"{mine}\"' or leave it out)"
        )


def _agent_of(actor: Any, agent_text: str) -> int:
    # an actor without agent ids is the same for every agent index
    high = actor.n_agents - 1 if actor.fleet_size else 2**31 - 1
    agent = int(_number("--agent", agent_text, 0, -1, high))
    if agent != float(agent_text):
        raise UsageError(f"--agent = {agent_text!r}: expected an integer")
    return agent


def _connect(url: str, sc: Any, key: bytes | None, gcs_sysid: int) -> tuple[Any, VehicleClock]:
    from skyfleet.flight.mavlink_fleet import FleetError, MavlinkFleet

    clock = VehicleClock()
    try:
        keys = None if key is None else [key]
        fleet = MavlinkFleet(
            [url], sc.flight, clock.now, source_system=gcs_sysid, signing_keys=keys
        )
    except (ValueError, OSError) as err:
        raise UsageError(f"--connect = {url!r}: {err}") from None
    clock.source = lambda: float(fleet.state.vehicle_time_s[0])
    fleet.state.on_text = lambda i, text: progress(f"autopilot: {text}")
    try:
        fleet.connect(timeout_s=10.0)
        fleet.wait_for(fleet.state.known, 10.0, "no position or landed state")
    except FleetError as err:
        fleet.close()
        raise UsageError(f"--connect = {url!r}: {err}") from None
    return fleet, clock


def main(args: argparse.Namespace) -> int:
    sc, _ = scenario_from_args(args)
    episode_s = sc.sim.slots * sc.sim.slot_s
    duration = _number("--duration", args.duration, episode_s, 0.0, 1e6)
    altitude = _number("--altitude", args.altitude, sc.flight.altitude_min_m, 0.0, 1e4)
    landing_timeout = _number("--landing-timeout", args.landing_timeout, 180.0, 0.0, 1e5)
    actor, agent = _policy(args.policy, args.agent, sc)
    obs = OwnObservation(sc, sc.comms.neighbor_slots, agent)
    mesh = MeshWatch(args.mesh) if args.mesh else None
    key = vehicle_key_from_args(args, args.connect)
    gcs = gcs_sysid_from_args(args)
    fleet, clock = _connect(args.connect, sc, key, gcs)
    try:
        return _fly(
            args,
            sc,
            fleet,
            clock,
            Flight(fleet, clock, actor, obs, sc, agent, mesh),
            duration,
            altitude,
            landing_timeout,
        )
    finally:
        fleet.close()
        if mesh is not None:
            mesh.close()


def _fly(
    args: argparse.Namespace,
    sc: Any,
    fleet: Any,
    clock: VehicleClock,
    flight: Flight,
    duration: float,
    altitude: float,
    landing_timeout: float,
) -> int:
    from skyfleet.flight.mavlink_fleet import FleetError

    ap = fleet.autopilot[0]
    on_ground = bool(fleet.landed[0])
    progress(f"{args.connect}: {ap} autopilot, {'on the ground' if on_ground else 'in the air'}")
    cap, v_max = float(fleet.autopilot_v_max_mps[0]), float(fleet.shaper.v_lim_mps[0])
    progress(
        f"flying within {sc.flight.v_max_mps:g} m/s (the scenario's v_max)"
        if not math.isfinite(cap)
        else f"flying within {min(cap, sc.flight.v_max_mps):g} m/s: min(scenario v_max "
        f"{sc.flight.v_max_mps:g}, the autopilot's {cap:g})"
    )
    timeout = float(fleet.link_timeout_s[0])
    if math.isfinite(timeout):
        progress(f"the autopilot flies on {timeout:g} s without a setpoint before it brakes")
    took_off = False
    with StopRequest() as stop:
        try:
            progress(f"taking off to {altitude:g} m" if on_ground else "taking over in the air")
            fleet.take_off([altitude], timeout_s=120.0)
            took_off = on_ground  # the take-off height reached (take_off returned)
        except FleetError as err:
            progress(f"take-off failed: {err}")
            flight.end = "takeoff_failed"
            flown = 0.0
        else:
            progress(f"in {'OFFBOARD' if ap == 'px4' else 'GUIDED'}: flying for {duration:g} s")
            flown = flight.run(duration, stop)
        landed, landing_s = flight.finish(landing_timeout)
    out = {
        "connect": args.connect,
        "autopilot": ap,
        "took_off": took_off,
        "v_max_mps": round(v_max, 3),
        "autopilot_v_max_mps": round(cap, 3) if math.isfinite(cap) else None,
        "vehicle_link_timeout_s": round(timeout, 3) if math.isfinite(timeout) else None,
        "decisions": flight.decisions,
        "duration_s": round(flown, 3),
        "max_speed_mps": round(flight.max_speed_mps, 3),
        "faults": flight.monitor.faults,
        "end": flight.end,
        "landed": landed,
        "landing_s": None if landing_s is None else round(landing_s, 3),
        "setpoint_hz": float(np.nan_to_num(fleet.setpoint_hz()[0])),
        "policy": args.policy,
        "scenario": sc.name,
    }
    print(json.dumps(out) if args.json else format_summary(out), flush=True)
    if flight.end == "interrupted":
        return 130
    return 0 if landed and flight.end != "takeoff_failed" else 1


def format_summary(out: dict[str, Any]) -> str:
    faults = ", ".join(f"{x['kind']} at {x['at_s']:g} s" for x in out["faults"]) or "none"
    landing = "n/a" if out["landing_s"] is None else f"{out['landing_s']:.1f} s"
    return "\n".join(
        [
            f"fly {out['connect']}  autopilot {out['autopilot']}  policy {out['policy']}",
            f"  decisions      {out['decisions']} over {out['duration_s']:.1f} s ({out['end']})",
            f"  max speed      {out['max_speed_mps']:.2f} m/s",
            f"  setpoints      {out['setpoint_hz']:.1f} Hz",
            f"  faults         {faults}",
            f"  landed         {'yes' if out['landed'] else 'NO'} (landing {landing})",
        ]
    )
