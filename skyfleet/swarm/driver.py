"""The SIL swarm: N vehicles, the medium, the ground devices and N agents, on one sim clock.

`Swarm(spec).run()` builds the run's parts — the world of the seed, the chain (none, the
closed form as one service in the driver, or with the real SS-PBFT engine every agent's own
replica and ledger, `swarm.consensus`), the link keys from the run's one consortium, one
agent per aircraft, and once the vehicles fly the signed endpoints, the router over the
medium and the ground devices — starts the vehicles (or, with `connect`, uses running ones,
whose own clocks run at wall time × `speedup`), takes them over in GUIDED at their altitude,
and hands the run to its event loop in simulation time (`swarm.loop.LockstepLoop`: the
vehicles stepped on the lockstep clock, the agents' frames through the medium, each slot's
phases). At the end it lands vehicles it did not start and reports (`swarm.reporting`).

With `speedup` set the loop also waits for wall time, so that sim time runs at most `speedup`
× wall time (1 = real time); without it the swarm runs as fast as the CPUs allow. The same
seed gives the same draws either way (the vehicles wait for the loop). Without the real
engine's timing, the run is bit-reproducible on a seed.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from skyfleet.comms import dialect
from skyfleet.config import Scenario
from skyfleet.flight.guidance import orbit_radius_limit
from skyfleet.flight.lockstep import LockstepDriver, WallClock, create_lockstep_file
from skyfleet.flight.mavlink_fleet import MavlinkFleet
from skyfleet.lacnet.adversaries import BYZANTINE
from skyfleet.lacnet.world import World
from skyfleet.record import RecordSpec, open_recorder
from skyfleet.swarm import reporting
from skyfleet.swarm.agent import SchemeView, make_agents
from skyfleet.swarm.ground import GroundDevices
from skyfleet.swarm.links import build_links, link_table
from skyfleet.swarm.loop import LockstepLoop
from skyfleet.swarm.reporting import SwarmRecording
from skyfleet.swarm.service import AgentChain, ChainService, equip
from skyfleet.swarm.tally import Tally
from skyfleet.swarm.vehicles import VehicleProcesses
from skyfleet.swarm.wire import Inbox
from skyfleet.trust.keys import make_consortium


@dataclass(frozen=True)
class SwarmSpec:
    scenario: Scenario
    seed: int
    duration_s: float
    scheme: Any
    """A `brain.schemes` scheme object (reset here with the swarm's view)."""
    speedup: float | None = None
    """Sim time per wall time at most (1: real time); None: as fast as it goes."""
    record: RecordSpec | None = None
    """Where the run's Rerun recording goes (a file, a live server, a viewer)."""
    ledger_dir: str | None = None
    """Each node's ledger as its own SQLite file here (node-NN.db); None: a temporary one."""
    keys: str | None = None
    """The consortium's keys (`trust.keys.make_consortium`): None — fresh from the OS CSPRNG;
    a key store directory; or "deterministic-test-keys" (tests only)."""
    autopilot: str = "ardupilot"
    connect: tuple[str, ...] = ()
    """Fly these running vehicles (``udpout:HOST:PORT`` each, one per aircraft) instead of
    starting our own; their clock is wall time × `speedup`."""
    sign_vehicles: bool = True
    """The sitl vehicles started here each get a fresh MAVLink 2 signing key, and the link to
    them is signed (False: unsigned vehicles, as a stock autopilot out of the box)."""
    vehicle_key: bytes | None = None
    """With `connect`: the signing key of the running vehicles (None: an unsigned link)."""
    gcs_sysid: int = 255
    """The system id of the vehicle link's heartbeat and commands (ArduPilot's SYSID_MYGCS)."""
    on_exit: str = "land"
    """With `connect`: "land" (where each is) or "rtl" every vehicle flown at the end, then
    wait until each is landed and disarmed (vehicles the swarm started are stopped)."""
    on_progress: Callable[[float], None] | None = None


def spec_keys(key: bytes | None, n: int) -> list[bytes] | None:
    """One signing key for each of `n` running vehicles (None: unsigned)."""
    return None if key is None else [key] * n


class Swarm:
    """One SIL run (see the module docstring)."""

    def __init__(self, spec: SwarmSpec) -> None:
        self.sc = sc = spec.scenario
        self.run_spec = spec
        self.n = sc.n_uav
        self.dt = sc.sim.slot_s
        self.world = World.draw(sc, spec.seed)
        self._stations = self.world.pos_enu_m[:, :2].copy()
        """Where the aircraft were launched: the centres of orbits (`flight.guidance`)."""
        self._orbit_limit = orbit_radius_limit(self._stations, sc.flight.d_min_m)
        self.mod = dialect.load()
        adv = self.world.adversaries
        self.tally = Tally(sc, adv.malicious, self.world.hardware.cpu_max_hz)
        self.by_agents = sc.trust.enabled and sc.trust.engine == "pbft"
        """The real engine: every agent runs its own replica (`swarm.consensus`)."""
        self.chain: ChainService | AgentChain
        if self.by_agents:
            self.chain = AgentChain(sc, spec.seed, self.tally.slot_of, spec.keys)
        else:
            self.chain = ChainService(
                sc, spec.seed, adv.role == BYZANTINE, self.tally.slot_of, None, spec.keys
            )
        cons = (
            self.chain.consortium
            if isinstance(self.chain, AgentChain)
            else make_consortium(self.n, spec.seed, spec.keys)
        )
        self.link_keys = link_table(cons)
        """Every node's and the ground gateway's link key: from the run's one consortium (fresh
        keys unless `spec.keys` names a key store or the test keys)."""
        rep = (lambda: self.chain.score) if self.chain.enabled else None
        self.agents = make_agents(self.world, sc, spec.seed, rep)
        if isinstance(self.chain, ChainService) and self.chain.enabled:
            for a in self.agents:
                a.offload.chain_overhead = self.chain.task_overhead
        self.inboxes = [Inbox(i) for i in range(self.n)]
        self.recording: SwarmRecording | None = None
        self.loop = LockstepLoop(self)

    @property
    def now(self) -> float:
        """The swarm's sim time, s (`LockstepLoop.now`)."""
        return self.loop.now

    # ------------------------------------------------------------- set-up

    def _links(self) -> None:
        self.links = build_links(
            self.mod,
            self.sc,
            self.run_spec.seed,
            self.link_keys,
            self._unix_now,
            lambda: self.now,
            lambda: self.fleet.pos_enu_m,
            self.fleet.period_s,
        )
        self.endpoints, self.router = self.links.endpoints, self.links.router
        self.ports, self.ground_signer = self.links.ports, self.links.ground_signer
        hw, st = self.world.hardware, self.world.streams
        self.ground = GroundDevices(self.sc, hw.dev_pos_enu_m, hw.dev_rate, st.tasks, st.channel)

    def _ledger_paths(self, tmp: str) -> list[Path]:
        where = Path(self.run_spec.ledger_dir or tmp)
        where.mkdir(parents=True, exist_ok=True)
        paths = [where / f"node-{a.node:02d}.db" for a in self.agents]
        for path in paths:
            if path.exists():
                raise FileExistsError(f"{path}: a ledger is never overwritten")
        return paths

    def _replicas(self, tmp: str) -> None:
        """With the real chain engine, every node keeps its own ledger file and runs its own
        SS-PBFT replica; its agent observes that ledger's reputations."""
        if not isinstance(self.chain, AgentChain):
            return
        paths = self._ledger_paths(tmp)
        ids = self.chain.consortium.identities
        self.chain.add_nodes(
            [
                equip(a, self.sc, self.world, ids[a.node], self.chain.genesis, str(path))
                for a, path in zip(self.agents, paths, strict=True)
            ]
        )

    def _unix_now(self) -> float:
        return self._t_unix0 + self.now

    # ------------------------------------------------------------- the event queue

    # ------------------------------------------------------------- one slot's phases

    # ------------------------------------------------------------- the loop

    # ------------------------------------------------------------- run

    def run(self) -> dict:
        spec, sc = self.run_spec, self.sc
        self.slots = max(1, int(round(spec.duration_s / self.dt)))
        self.scheme = spec.scheme
        self.scheme.reset(SchemeView.of(self.agents, sc), spec.seed)
        self._t_unix0 = time.time()
        with tempfile.TemporaryDirectory(prefix="skyfleet-swarm-") as tmp:
            self._replicas(tmp)
            if spec.connect:
                self._connect_and_fly(list(spec.connect))
            else:
                self._spawn_and_fly(tmp)
        return self.summary()

    def _spawn_and_fly(self, tmp: str) -> None:
        """N sitl vehicles of our own, on one lockstep clock the loop advances."""
        spec, sc = self.run_spec, self.sc
        clock = Path(tmp) / "lockstep.clock"
        create_lockstep_file(clock, self.n, limit_s=0.0)
        vehicles = VehicleProcesses(
            sc, self.world.pos_enu_m, clock, autopilot=spec.autopilot, signed=spec.sign_vehicles
        )
        with LockstepDriver(clock) as self.drv:
            try:
                vehicles.start()
                self._fly(vehicles.addresses, vehicles.signing_keys)
            finally:
                self._close(vehicles)

    def _connect_and_fly(self, addresses: list[str]) -> None:
        """Vehicles already running, on their own clocks: sim time is wall time × speedup
        (the rate they run at; 1 for real ones)."""
        with WallClock(self.run_spec.speedup or 1.0) as self.drv:
            try:
                self._fly(addresses, spec_keys(self.run_spec.vehicle_key, len(addresses)))
            finally:
                self._leave_safe()
                self._close(None)

    def _fly(self, addresses: list, signing_keys: list[bytes] | None) -> None:
        """Take the vehicles over, then run the loop (and write the recording if asked)."""
        spec, sc = self.run_spec, self.sc
        self.fleet = MavlinkFleet(
            addresses,
            sc.flight,
            self.drv.slowest,
            source_system=spec.gcs_sysid,
            advance=self.drv.step,
            signing_keys=signing_keys,
        )
        self.fleet.connect(timeout_s=30.0)
        self.fleet.take_off(self.world.pos_enu_m[:, 2])
        self.fleet.restart_setpoint_count()  # the swarm's stream, not the take-over's
        self._links()
        if spec.record:
            counts = ["dropped_frames", "medium"]
            if any(a.replica is not None for a in self.agents):
                counts.append("ledger_height")
            self.recording = SwarmRecording(self, open_recorder(spec.record, counts=counts))
        self._wall0 = time.monotonic()
        self.t0_sim = self.drv.slowest()
        """Vehicle sim time when the swarm's clock starts (after the take-over)."""
        self.loop.run()
        self.wall_s = time.monotonic() - self._wall0
        if self.recording is not None:
            self.recording.close()  # only a finished run writes its file

    def _leave_safe(self, timeout_s: float = 180.0) -> None:
        """Vehicles the swarm did not start stay where it leaves them: land (or RTL) every one
        it flew and wait until each is landed and disarmed (bounded), as `skyfleet fly` does.
        A vehicle that does not confirm is named on stderr."""
        import sys

        from skyfleet.flight.mavlink_fleet import FleetError

        fleet = getattr(self, "fleet", None)
        if fleet is None or not fleet.state.heard["HEARTBEAT"].all():
            return
        try:
            fleet.leave(self.run_spec.on_exit, timeout_s)
            self.left_landed = True
        except FleetError as err:
            print(f"skyfleet swarm: vehicles not confirmed landed: {err}", file=sys.stderr)
            self.left_landed = False

    def _close(self, vehicles) -> None:
        for a in self.agents:  # every append is one transaction: the files stay consistent
            if a.replica is not None:
                a.replica.close()
        if hasattr(self, "links"):
            self.links.close()
        if hasattr(self, "fleet"):
            self.fleet.close()
        if vehicles is not None:
            vehicles.stop()

    def summary(self) -> dict:
        """The run's JSON (`swarm.reporting.summary`)."""
        return reporting.summary(self)


__all__ = ["SchemeView", "Swarm", "SwarmSpec"]
