"""A node's own vehicle (`swarm.node.Node`): its MAVLink link (a `MavlinkFleet` of one), taken
over in its guided mode at the launch altitude; the velocity of a decision (the fast path's
guidance about the launch station); the traffic its setpoint shaper keeps d_min from and the
closest neighbour measured where a setpoint is shaped; `fly`'s fault rules on it
(`swarm.faults`); and the landing at the end."""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from skyfleet.flight.guidance import orbit_radius_limit, velocity_command
from skyfleet.flight.mavlink_fleet import FleetError, MavlinkFleet
from skyfleet.swarm.faults import FLY, FaultMonitor
from skyfleet.swarm.radio import SwarmClock

Traffic = Callable[[], tuple[np.ndarray, np.ndarray]]
"""Where the neighbours heard lately are now and how they move: (M, 3) positions, velocities."""


class NodeVehicle:
    """Aircraft `i`'s vehicle, flown on the swarm clock (see the module docstring)."""

    def __init__(self, cfg: Any, world: Any, clock: SwarmClock, traffic: Traffic) -> None:
        self.cfg, self.sc, self.i = cfg, cfg.scenario, cfg.node
        self.world, self.clock, self.traffic = world, clock, traffic
        stations = world.pos_enu_m[:, :2]
        self.station = stations[self.i : self.i + 1].copy()
        self.orbit_limit = orbit_radius_limit(stations, self.sc.flight.d_min_m)[self.i : self.i + 1]
        self.fleet: MavlinkFleet | None = None
        self.monitor = FaultMonitor()
        """`fly`'s fault rules on this vehicle: lost link, taken over, bad decisions."""
        self.min_sep_m = math.inf
        """The closest neighbour heard, m (beacons, extrapolated)."""
        self._braked = False
        self._faults_seen = 0

    def take_off(self, timeout_s: float = 30.0) -> None:
        """Connect to the autopilot and take it over in guided mode at the launch altitude (as
        `skyfleet fly` does: from the ground, or in the air)."""
        cfg, sc = self.cfg, self.sc
        keys = None if cfg.vehicle_key is None else [cfg.vehicle_key]
        self.fleet = f = MavlinkFleet(
            [cfg.vehicle],
            sc.flight,
            self.clock.now,
            source_system=cfg.gcs_sysid,
            advance=lambda dt: time.sleep(self.clock.wall_s(dt)),
            signing_keys=keys,
        )
        f.connect(timeout_s=timeout_s)
        f.take_off(self.world.pos_enu_m[self.i : self.i + 1, 2])
        f.restart_setpoint_count()
        f.traffic = self.traffic

    def velocity(self, control_xy: np.ndarray, pos: np.ndarray) -> np.ndarray:
        """The (1, 3) velocity command of a decision's trajectory control at `pos`
        (v_max-limited, orbits about the launch station)."""
        fc, cmd = self.sc.flight, np.zeros((1, 3))
        cmd[:, :2] = velocity_command(
            fc.trajectory, np.asarray(control_xy, dtype=float)[None, :2], pos[None, :2],
            self.station, fc.v_max_mps, self.orbit_limit, self.sc.sim.slot_s,
        )  # fmt: skip
        return cmd

    def own(self) -> tuple[np.ndarray, np.ndarray]:
        """The vehicle's position and velocity from its telemetry (ENU)."""
        assert self.fleet is not None
        return self.fleet.pos_enu_m[0].copy(), self.fleet.vel_enu_mps[0].copy()

    def separation(self) -> None:
        """Note the closest neighbour heard now."""
        own, _ = self.own()
        pos, _ = self.traffic()
        if len(pos) and np.all(np.isfinite(own)):
            self.min_sep_m = min(self.min_sep_m, float(np.min(np.linalg.norm(pos - own, axis=1))))

    def faults(self, silent_wall_s: float) -> str:
        """The fault rules (`swarm.faults`, `fly`'s) on the link's silence and the take-over
        watch's verdict: while they say hold the vehicle is braked at once and decisions are
        not flown (the agent goes on computing, offloading and voting); land ends the node's
        flight (`leave` lands it)."""
        assert self.fleet is not None
        f, mon, at = self.fleet, self.monitor, self.clock.now()
        mon.link(silent_wall_s, self.clock.speedup, at)
        w = f.watch
        mon.vehicle(bool(w.held[0]), bool(w.given_up[0]), w.faults[self._faults_seen :], at)
        self._faults_seen = len(w.faults)
        act = mon.action()
        if act != FLY and not self._braked:
            f.brake()
            kind = mon.faults[-1]["kind"] if mon.faults else act
            print(f"skyfleet node {self.i}: t={at:.1f} s: {kind}: hold", file=sys.stderr)
        self._braked = act != FLY
        return act

    def leave(self, how: str, timeout_s: float = 120.0) -> bool:
        """Land (or RTL) the vehicle and wait until it is down and disarmed; "hold" leaves it
        hovering. False where it did not confirm."""
        if self.fleet is None or how == "hold":
            return True
        try:
            self.fleet.leave(how, timeout_s)
            return True
        except FleetError:
            return False

    def close(self) -> None:
        if self.fleet is not None:
            self.fleet.close()


__all__ = ["NodeVehicle", "Traffic"]
