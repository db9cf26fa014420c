"""One agent flying one MAVLink autopilot with no peers — `skyfleet fly`'s runtime: its clock
(the vehicle's own time), its observation from its own telemetry, an optional watch on the
swarm's beacons, and the flight loop (one actor decision per slot, the velocity streamed by
`MavlinkFleet.tick`, the fault rules of `swarm.faults`, the landing at the end). Its parts are
testable on their own:

- `VehicleClock`: the agent's time — the vehicle's own clock (time_boot_ms), interpolated;
- `OwnObservation`: own features from telemetry (no neighbours, no tasks);
- `MeshWatch`: whether SKY_BEACONs still arrive on ``--mesh``;
- `Flight`: the loop.

numpy only: nothing on this path imports torch (a test checks it).
"""

from __future__ import annotations

import math
import socket
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from skyfleet.swarm.faults import FLY, LAND, MESH_SLOTS, FaultMonitor, check_controls

HOLDOVER_S = 0.25
"""A vehicle unheard for longer than this (its time, extrapolated) is silent: the agent's clock
runs on without it (`VehicleClock`)."""
RATE_WINDOW_S = 0.5
"""Wall seconds of reports over which the vehicle's clock rate is measured."""
HOLD_BEFORE_LAND_S = 1.0
WAIT_S = 0.002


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
        except OSError:  # the caller says where it was asked to listen
            self.sock.close()
            raise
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

    def run(self, duration_s: float, stop: Callable[[], bool]) -> float:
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
            asked = stop()
            if asked or act == LAND:
                self.end = "interrupted" if asked else "fault"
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


__all__ = ["Flight", "MeshWatch", "OwnObservation", "VehicleClock", "progress"]
