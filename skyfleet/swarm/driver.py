"""The SIL swarm: N vehicles, the medium, the ground devices and N agents, on one sim clock.

`Swarm(spec).run()` starts the vehicles (or, with `connect`, uses running ones, whose own
clocks run at wall time × `speedup`), takes them over in GUIDED at their altitude, and then
runs an event loop in simulation time:

* **vehicles** — on the lockstep clock the loop advances them one setpoint period (1/10 s) at
  a time; after each step it reads their telemetry and streams the agents' velocities
  (`flight.MavlinkFleet`, Ruckig-shaped, v_max- and d_min-limited);
* **medium** — every agent frame goes over UDP to the router (`comms.router`), which delivers
  it at the A2A model's time for the vehicles' telemetry positions, or drops it;
* **slots** — at each slot start the agents beacon, the ground devices' uploads are injected
  at their upload times; `DECISION_LAG_S` later every agent observes, the scheme acts on all
  rows at once (as in the fast path) and the agents apply their decisions;
* **agents** — messages and timers drive their offload protocol (`swarm.offload`) in sim time.

With `speedup` set the loop also waits for wall time, so that sim time runs at most `speedup`
× wall time (1 = real time); without it the swarm runs as fast as the CPUs allow. The same
seed gives the same draws either way (the vehicles wait for the loop).

The chain: `trust.enabled = false` runs without one (reputations measured by the contract
from the requesters' records, never observed, as the fast path's no-chain model); the closed
form runs as one chain service in the driver (`swarm.service.ChainService`). With the real
SS-PBFT engine every agent runs its own replica and ledger (`swarm.consensus`): a "round"
event every block interval starts each node's round, and everything else is their messages
over the medium.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from skyfleet.comms import dialect
from skyfleet.config import Scenario
from skyfleet.flight.guidance import orbit_radius_limit, velocity_command
from skyfleet.flight.lockstep import LockstepDriver, WallClock, create_lockstep_file
from skyfleet.flight.mavlink_fleet import MavlinkFleet
from skyfleet.lacnet.adversaries import BYZANTINE
from skyfleet.lacnet.slot import SlotView
from skyfleet.lacnet.world import World
from skyfleet.record import RecordSpec, open_recorder
from skyfleet.swarm.agent import DECISION_LAG_S, SchemeView, make_agents
from skyfleet.swarm.events import Event, EventQueue
from skyfleet.swarm.ground import GroundDevices
from skyfleet.swarm.links import build_links, link_table
from skyfleet.swarm.offload import Commit, Outcome, Record, Send, Spent, Timer
from skyfleet.swarm.service import AgentChain, ChainService, equip
from skyfleet.swarm.tally import Tally
from skyfleet.swarm.vehicles import VehicleProcesses
from skyfleet.swarm.wire import Inbox, TaskUpload, encode, frames
from skyfleet.trust.keys import make_consortium
from skyfleet.trust.ledger import Head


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
        self.now = 0.0
        self._events = EventQueue()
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
        self._rounds = 0
        """Consensus rounds started (with consensus by the agents)."""
        self.inboxes = [Inbox(i) for i in range(self.n)]
        self._finished: list[Outcome] = []
        self._uploading = 0
        self.recorder: Any = None
        self.last: SlotView | None = None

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

    def _each(self, cmd: str, args: Callable[[int], tuple]) -> list:
        """Every agent's answer to its method `cmd`, called with `args(i)`."""
        return [getattr(a, cmd)(*args(i)) for i, a in enumerate(self.agents)]

    def _round(self, r: int) -> None:
        """Consensus round r begins at every node (every block interval)."""
        self._rounds = r + 1
        pos = self.fleet.pos_enu_m.copy()
        speed = np.linalg.norm(self.fleet.vel_enu_mps[:, :2], axis=1)
        outs = [
            a.consensus.start_round(r, self.now, pos[i], speed[i])
            if a.consensus is not None
            else []
            for i, a in enumerate(self.agents)
        ]
        for i, o in enumerate(outs):
            self._take(i, o)
        nxt = (r + 2) * self.sc.trust.block_interval_s
        if nxt <= self.slots * self.dt + 1e-9:
            self._push(nxt, "round", -1, r + 1)

    def _honest_nodes(self) -> list:
        return [
            a.consensus
            for a in self.agents
            if a.consensus is not None and not a.consensus.byzantine
        ]

    def _chain_height(self) -> int:
        """Blocks of the rounds started so far, as the honest nodes' shard maps count them
        (-1 while none of them can count them yet)."""
        for c in self._honest_nodes():
            if self._rounds in c.first:
                return c.first[self._rounds]
        return -1

    def _behind(self) -> bool:
        """A node that is not Byzantine has not yet placed every round started."""
        nodes = self._honest_nodes()
        if not nodes:
            return False
        want = self._chain_height()
        return want < 0 or any(c.replica.height < want for c in nodes)

    def _unix_now(self) -> float:
        return self._t_unix0 + self.now

    # ------------------------------------------------------------- the event queue

    def _push(self, at_s: float, kind: str, node: int, item: Any) -> None:
        self._events.push(at_s, kind, node, item)

    def _take(self, node: int, outs: list) -> None:
        """Route an agent's outputs: frames, timers, and what the driver measures."""
        for o in outs:
            if isinstance(o, Send):
                if o.at_s <= self.now:
                    self._send(node, o)
                else:
                    self._push(o.at_s, "send", node, o)
            elif isinstance(o, Timer):
                self._push(o.at_s, "timer", node, o.key)
            elif isinstance(o, Outcome):
                self.tally.outcome(o)
                self._finished.append(o)
            elif isinstance(o, Record):
                self.chain.record(o, self.now)
            elif isinstance(o, Commit):
                self.chain.commit(o)
            elif isinstance(o, Spent):
                self.tally.spent(node, o.energy_j, o.cycles, o.task)

    def _send(self, node: int, o: Send) -> None:
        for m in frames(self.mod, o.msg):
            self.endpoints[node].send(m, self.ports[o.to])

    # ------------------------------------------------------------- one slot's phases

    def _slot_start(self, k: int) -> None:
        pos, vel = self.fleet.pos_enu_m.copy(), self.fleet.vel_enu_mps.copy()
        self.tally.reputation[k] = np.array(self.chain.score[: self.n], copy=True)
        for i, o in enumerate(self._each("start_slot", lambda i: (k, self.now, pos[i], vel[i]))):
            self._take(i, o)
        for up in self.ground.slot(k, pos):  # signed when sent, so stamps rise in send order
            self._push(up.arrive_s, "upload", up.task.requester, TaskUpload(up.task, up.device))
            self._uploading += 1
        self._push((k + 1) * self.dt, "slot_end", -1, k)
        self._push(k * self.dt + DECISION_LAG_S, "decide", -1, k)

    def _decide(self, k: int) -> None:
        pos, vel = self.fleet.pos_enu_m, self.fleet.vel_enu_mps
        views = self._each("observe", lambda i: (self.now, pos[i], vel[i]))
        obs = np.stack([v.obs for v in views])
        mask = np.stack([v.mask for v in views])
        target, control = self.scheme.act(obs, mask)
        acts = self._each("act", lambda i: (int(target[i]), np.asarray(control[i]), self.now))
        for i, o in enumerate(acts):
            self._take(i, o)
        vel_cmd = np.zeros((self.n, 3))
        fc = self.sc.flight
        vel_cmd[:, :2] = velocity_command(
            fc.trajectory,
            np.stack([a.velocity for a in self.agents]),
            pos[:, :2],
            self._stations,
            fc.v_max_mps,
            self._orbit_limit,
            self.dt,  # one command per slot
        )
        self.fleet.command(vel_cmd)

    def _slot_end(self, k: int) -> None:
        speed = np.linalg.norm(self.fleet.vel_enu_mps[:, :2], axis=1)
        self.tally.flight(k, speed, self.dt)
        tick = self.chain.advance((k + 1) * self.dt, self.fleet.pos_enu_m.copy(), speed)
        if tick.blocks or tick.msgs:
            self.tally.chain(tick)
        if self.recorder is not None:
            self._record_slot(k, tick)
        if k + 1 < self.slots:
            self._push((k + 1) * self.dt, "slot", -1, k + 1)
        else:
            self._push((k + 1) * self.dt, "keepalive", -1, k + 1)

    def _keepalive(self, k: int) -> None:
        """After the last slot, while tasks settle or ledgers catch up: beacons only."""
        pos, vel = self.fleet.pos_enu_m.copy(), self.fleet.vel_enu_mps.copy()
        for i, o in enumerate(self._each("beacon", lambda i: (self.now, pos[i], vel[i]))):
            self._take(i, o)
        self._push((k + 1) * self.dt, "keepalive", -1, k + 1)

    # ------------------------------------------------------------- the recording

    @property
    def scenario(self) -> Scenario:  # what a `Recorder` reads of an env
        return self.sc

    @property
    def dev_pos(self) -> np.ndarray:
        return self.world.hardware.dev_pos_enu_m

    @property
    def adv(self):
        return self.world.adversaries

    @property
    def neighbor_ids(self) -> np.ndarray:
        """(N, K) node behind each neighbour slot of the agents' last decisions (−1: none)."""
        views = [getattr(a, "view", None) for a in self.agents]
        nbrs = [() if v is None else v.neighbours for v in views]
        out = np.full((self.n, max(map(len, nbrs), default=0)), -1, dtype=np.int64)
        for i, nb in enumerate(nbrs):
            out[i, : len(nb)] = nb
        return out

    def _record_slot(self, k: int, tick) -> None:
        done, self._finished = self._finished, []
        off = [o for o in done if o.target != o.task.requester]
        self.last = SlotView(
            time_s=(k + 1) * self.dt,
            pos_enu_m=self.fleet.pos_enu_m.copy(),
            backlog_s=np.array([max(a.offload.busy_until_s - self.now, 0.0) for a in self.agents]),
            reputation=np.array(self.chain.score[: self.n], copy=True),
            offload_from=np.array([o.task.requester for o in off], dtype=np.int64),
            offload_to=np.array([o.target for o in off], dtype=np.int64),
            offload_ok=np.array([o.ok for o in off], dtype=bool),
            chain=tick,
            so_far=self.tally.so_far(),
        )
        rec = self.recorder
        rec.log_slot(self)
        rec.log_counts(self.now, "dropped_frames", self._dropped())
        rec.log_counts(self.now, "medium", self.router.medium.stats.lost)
        heights = {f"uav_{a.node}": a.replica.height for a in self.agents if a.replica is not None}
        if heights:
            rec.log_counts(self.now, "ledger_height", heights)

    # ------------------------------------------------------------- the loop

    def _deliver(self) -> None:
        """Frames due at the router go out; every agent takes what reached it."""
        self.router.flush()
        for i, ep in enumerate(self.endpoints):
            for m, _addr in ep.receive(0.0):
                msg = self.inboxes[i].take(m, self.now)
                if msg is not None:
                    self._take(i, self.agents[i].on_message(msg, self.now))
        self.router.poll(0.0)

    def _handle(self, ev: Event) -> None:
        if ev.kind == "send":
            self._send(ev.node, ev.item)
        elif ev.kind == "upload":
            self._uploading -= 1
            frame = self.ground_signer.pack(encode(self.mod, ev.item))
            self.router.inject(ev.node, frame, self.now)
        elif ev.kind == "timer":
            self._take(ev.node, self.agents[ev.node].on_timer(ev.item, self.now))
        elif ev.kind == "slot":
            self._slot_start(ev.item)
        elif ev.kind == "decide":
            self._decide(ev.item)
        elif ev.kind == "slot_end":
            self._slot_end(ev.item)
        elif ev.kind == "keepalive":
            self._keepalive(ev.item)
        elif ev.kind == "round":
            self._round(ev.item)

    def _next_time(self, tick_s: float) -> float:
        t = tick_s
        at = self._events.next_at()
        if at is not None:
            t = min(t, at)
        due = self.router.next_due()
        if due is not None:
            t = min(t, due)
        return max(t, self.now)

    def _pace(self, t_s: float) -> None:
        if self.run_spec.speedup and not self.run_spec.connect:  # a WallClock paces itself
            wait = self._wall0 + t_s / self.run_spec.speedup - time.monotonic()
            if wait > 0:
                time.sleep(wait)

    def _pending(self) -> int:
        """Tasks not settled yet: at an agent, or still on their way up from the ground."""
        return self._uploading + sum(len(a.offload.pending) for a in self.agents)

    def _loop(self) -> None:
        """Run the slots, then drain: tasks released in the last slots run to their outcome
        (no new tasks, at most T^max + a retry past the end), as the fast path settles every
        task of a slot in that slot, and every honest node's ledger catches up with the
        chain (beacons go on each slot)."""
        end = self.slots * self.dt
        drain_end = end + 60.0  # a task in a deep fade may take many seconds to upload
        tick = self.fleet.period_s
        next_tick = tick
        self._push(0.0, "slot", -1, 0)
        if self.by_agents and self.sc.trust.block_interval_s <= end + 1e-9:
            self._push(self.sc.trust.block_interval_s, "round", -1, 0)
        while self.now < end - 1e-9 or (
            (self._pending() or self._behind()) and self.now < drain_end
        ):
            t = self._next_time(next_tick)
            self._pace(t)
            if t >= next_tick - 1e-9:  # the vehicles' clock runs _t0_sim ahead of the swarm's
                self.drv.step(self._t0_sim + next_tick - self.drv.slowest())
                self.now = next_tick
                self.fleet.poll()
                self.fleet.tick()
                next_tick += tick
                if self.run_spec.on_progress:
                    self.run_spec.on_progress(self.now)
            else:
                self.now = t
            self._deliver()
            while (ev := self._events.pop_due(self.now + 1e-12)) is not None:
                self._handle(ev)
                self._deliver()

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
            self.recorder = open_recorder(spec.record, counts=counts)
            self.recorder.start(self)
        self._wall0 = time.monotonic()
        self._t0_sim = self.drv.slowest()
        """Vehicle sim time when the swarm's clock starts (after the take-over)."""
        self._loop()
        self.wall_s = time.monotonic() - self._wall0
        if self.recorder is not None:
            self.recorder.close()  # only a finished run writes its file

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
            fleet.brake()
            (fleet.rtl if self.run_spec.on_exit == "rtl" else fleet.land)(timeout_s=10.0)
            fleet.wait_landed(timeout_s=timeout_s)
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

    def _dropped(self) -> dict[str, int]:
        """Frames dropped so far: by the agents' endpoints (a foreign source), gates and inboxes
        (a message not from its signer, or not for this node) per reason, and by the medium."""
        dropped: dict[str, int] = {}
        gates = [
            e.gate.dropped | e.dropped | box.refused
            for e, box in zip(self.endpoints, self.inboxes, strict=True)
        ]
        for g in gates:
            for k, v in g.items():
                dropped[k] = dropped.get(k, 0) + v
        for k, v in self.router.dropped.items():
            dropped[f"medium_{k}"] = v
        return dropped

    def summary(self) -> dict:
        m = self.tally.metrics(self.slots)
        m.invalid_actions = int(sum(a.invalid_actions for a in self.agents))
        m.fake_jobs = int(sum(a.fake_jobs for a in self.agents))
        out = m.summary(self.dt)
        adv, rep = self.world.adversaries, self.chain.score
        out["nodes"] = [
            {
                "id": i,
                "malicious": bool(adv.malicious[i]),
                "role": ["honest", "byzantine", "selfish"][int(adv.role[i])],
                "reputation": round(float(rep[i]), 6),
            }
            for i in range(self.n)
        ]
        out["chain"] = self.chain.enabled
        out.update(self.chain.stats())
        out["dropped_frames"] = self._dropped()
        out["min_separation_m"] = float(self.fleet.min_separation_m())
        out["vehicle_faults"] = self._vehicle_faults()
        hz = self.fleet.setpoint_hz()
        out["setpoint_hz_min"] = float(np.nanmin(hz)) if np.isfinite(hz).any() else 0.0
        out.update(self._ledgers())
        out["wall_s"] = self.wall_s
        if self.run_spec.connect:
            out["vehicles_landed"] = getattr(self, "left_landed", False)
        return out

    def _vehicle_faults(self) -> list[dict]:
        """Take-overs the fleet noticed (`flight.mavlink_fleet.ModeWatch`), on the swarm's
        clock (the vehicles' clock runs `_t0_sim` ahead: the take-off)."""
        out = []
        for f in self.fleet.watch.faults:
            g = dict(f)
            for key in ("at_s", "back_at_s", "landed_at_s"):
                if key in g:
                    g[key] = round(float(g[key]) - self._t0_sim, 3)  # type: ignore[arg-type]
            out.append(g)
        return out

    def _ledgers(self) -> dict:
        """Each node's ledger head (node id → {"height", "hash"}) and what its sync did."""
        reps = [(a, a.replica) for a in self.agents if a.replica is not None]
        honest = {r.head_hash for _, r in reps if not r.forge}  # Byzantine nodes aside
        sync: dict[str, int] = {}
        for _, r in reps:
            for key, v in (r.stats + r.refused).items():
                sync[key] = sync.get(key, 0) + v
        return {
            # the last block's height, as `run --json` and `ledger verify --head` give it
            "ledger_heads": {
                str(a.node): Head(r.height - 1, r.head_hash).as_dict() for a, r in reps
            },
            "ledger_height": max(self._chain_height(), 0),
            "ledgers_agree": len(honest) <= 1
            and all(r.height == self._chain_height() for _, r in reps if not r.forge),
            "ledger_sync": sync,
        }


__all__ = ["SchemeView", "Swarm", "SwarmSpec"]
