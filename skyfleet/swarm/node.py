"""One aircraft's whole agent as a program of its own (`skyfleet node`), as on a companion
computer: nothing in it assumes the other aircraft share its machine.

A `Node` holds

* **its vehicle**: a MAVLink link to its own autopilot (`flight.MavlinkFleet` of one: udpout /
  udp / tcp / serial, signed where a key is given), taken over in its guided mode at its
  altitude, its Ruckig-shaped velocity stream at the setpoint rate (v_max-limited, kept d_min
  from the neighbours it hears: their beacons' positions and velocities, extrapolated), and the
  take-over rule (`ModeWatch`);
* **its agent** (`swarm.agent.Agent`, the same sans-IO object the lockstep swarm runs): beacons,
  neighbour table, observation, the offload protocol;
* **its own decision** each slot: the scheme acts on its row alone (a scheme that needs the
  whole fleet at once — `gto`, `flao` — is refused by the command);
* **its chain**: its own SS-PBFT replica and SQLite ledger (with `trust.enabled`); the
  transactions its offloads produce (a provider's commitment, a requester's record) are signed
  by it and go to its shard like any other;
* **its keys** (`swarm.kit`): its Ed25519 identity, the genesis and the link-key table;
* **its radio**: one signed UDP endpoint that talks only to the medium (`skyfleet medium`, or a
  real network's relay) — frames for node j go to the medium's port for j;
* **its tasks**: the SKY_TASKs the ground gateway uploads to it;
* **its clock**: the swarm clock (`radio.SwarmClock`: an agreed start, the vehicles' rate).

Time runs in simulation seconds on that clock; the event loop sleeps on the endpoint's socket
until the next event, timer or setpoint is due. It stops `drain_s` after the last slot (tasks
settle, ledgers catch up), lands or hands back its vehicle as asked, and reports what it
measured (`report`): its own tasks' outcomes, the energy it spent, its ledger's head, the
frames it refused, its setpoint rate and the closest neighbour it heard.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from skyfleet.comms import dialect
from skyfleet.comms.endpoint import UdpEndpoint
from skyfleet.comms.signing import FrameGate, FrameSigner
from skyfleet.flight.mavlink_fleet import MavlinkFleet
from skyfleet.lacnet.adversaries import BYZANTINE
from skyfleet.lacnet.controls import hold_station
from skyfleet.lacnet.world import World
from skyfleet.swarm.agent import DECISION_LAG_S, Agent, SchemeView, make_agent
from skyfleet.swarm.events import Event, Runtime
from skyfleet.swarm.faults import FLY, LAND, check_bounds
from skyfleet.swarm.kit import Kit
from skyfleet.swarm.node_vehicle import NodeVehicle
from skyfleet.swarm.offload import Commit, Outcome, Record, Send, Spent
from skyfleet.swarm.radio import HELLO_S, SwarmClock, hello
from skyfleet.swarm.service import commitment_of, equip, record_of
from skyfleet.swarm.wire import Beacon, Inbox, TaskUpload, frames

TRAFFIC_S = 5.0
"""A neighbour's beacon older than this (sim s) is no longer flown around (it is gone)."""
TRAFFIC_BEACON_S = 0.5
"""Between slot beacons, a node beacons this often (sim s) to the neighbours near enough to
matter for separation: at v_max a slot-old position is a slot of flight away (62 m at 25 m/s
and 2.5 s), too far to keep d_min on."""


@dataclass(frozen=True)
class NodeConfig:
    scenario: Any
    seed: int
    node: int
    kit: Kit
    vehicle: str
    """The autopilot's MAVLink URL (`flight.transports`)."""
    mesh: tuple[str, int]
    """The medium's address: its own port (hellos; the one source of every frame it delivers);
    frames for node j go to port + 1 + j."""
    clock: SwarmClock
    duration_s: float
    scheme: Any
    drain_s: float = 15.0
    ledger_path: str | None = None
    resume: bool = False
    """Continue the ledger at `ledger_path` (a restarted node: its blocks replayed, the rest
    synced from its peers) instead of starting a new one."""
    vehicle_key: bytes | None = None
    gcs_sysid: int = 255
    bind: tuple[str, int] = ("127.0.0.1", 0)
    on_exit: str = "land"
    """"land" where it is, "rtl", or "hold" (leave it hovering in guided mode)."""


class OneRow:
    """A fleet scheme deciding for one aircraft: the node's row at its own index of an
    N-row observation, as the fast path would call it (a learned actor reads the row's index
    as the agent's id); the schemes that may do this decide each row from that row alone."""

    def __init__(self, scheme: Any, agent: Agent, sc, seed: int) -> None:
        self.scheme, self.i, self.n = scheme, agent.node, sc.n_uav
        view = SchemeView(
            n=self.n,
            k=agent.layout.k,
            layout=agent.layout,
            scales=agent.scales,
            control_low=np.tile(agent.ctrl_low, (self.n, 1)),
            control_high=np.tile(agent.ctrl_high, (self.n, 1)),
            scenario=sc,
        )
        scheme.reset(view, seed)

    def act(self, obs: np.ndarray, mask: np.ndarray) -> tuple[int, np.ndarray]:
        """The scheme's decision for this aircraft (every row holds its observation, so that
        no row is a degenerate one; the schemes run here decide each row from itself)."""
        all_obs = np.broadcast_to(obs, (self.n, len(obs))).copy()
        all_mask = np.broadcast_to(mask, (self.n, len(mask))).copy()
        target, control = self.scheme.act(all_obs, all_mask)
        return int(target[self.i]), np.asarray(control[self.i], dtype=float)


class Node(Runtime):
    """One aircraft's agent program (see the module docstring)."""

    def __init__(self, cfg: NodeConfig) -> None:
        super().__init__()
        self.cfg = cfg
        sc = self.sc = cfg.scenario
        self.i = i = cfg.node
        self.dt = sc.sim.slot_s
        self.clock = cfg.clock
        self.world = World.draw(sc, cfg.seed)
        self.agent = make_agent(self.world, sc, cfg.seed, i, None)
        self.agent.beacon_window_s = self.dt  # a peer's beacon may reach it after it decides
        self.consensus = None
        if sc.trust.enabled:
            kit = cfg.kit
            assert kit.identity is not None and kit.genesis is not None
            self.consensus = equip(
                self.agent, sc, self.world, kit.identity, kit.genesis, str(cfg.ledger_path),
                resume=cfg.resume,
            )  # fmt: skip
        self.decider = OneRow(cfg.scheme, self.agent, sc, cfg.seed)
        self.mod = dialect.load()
        links = cfg.kit.links
        signer = FrameSigner(self.mod, i, links[i], self.clock.unix)
        self.endpoint = UdpEndpoint(signer, FrameGate(self.mod, links, self.clock.unix), cfg.bind)
        self.endpoint.accept_from = cfg.mesh
        self.inbox = Inbox(i)
        self.vehicle = NodeVehicle(cfg, self.world, self.clock, self._traffic)
        self.slots = max(1, int(round(cfg.duration_s / self.dt)))
        self.handlers = {
            "send": lambda ev, now: self.send(self.i, Send(ev.item.to, ev.item.msg, now)),
            "timer": lambda ev, now: self._take(self.agent.on_timer(ev.item, now)),
            "slot": lambda ev, now: self._slot(ev.item, now),
            "decide": lambda ev, now: self._decide(ev.item, now),
            "round": lambda ev, now: self._round(ev.item, now),
            "beacon": self._beacon,
            "traffic": self._traffic_beacon,
        }
        self.outcomes: list[Outcome] = []
        self.spent_energy: list[Spent] = []
        self.prop_speed: dict[int, float] = {}
        """Per slot: the vehicle's horizontal speed at the slot's end (for propulsion)."""
        self.seen_rep: dict[int, list[float]] = {}
        """Per slot: the reputations this node observed when it decided."""
        self.sent = 0
        self.uploads = 0
        self.lateness: dict[str, list[float]] = {"decide": [], "beacon": [], "neighbours": []}
        """How late each decision ran, how late each slot beacon heard arrived after its
        slot's start (sim s), and how many neighbours each decision had."""
        self.rounds = 0
        """Consensus rounds started; the chain then holds `consensus.first[rounds]` blocks."""
        self.first_slot: int | None = None
        self.fleet: MavlinkFleet | None = None
        """The vehicle's link, once `take_off` has it (`NodeVehicle.fleet`)."""
        self.end = "done"
        """How the flight ended: "done", "fault" (the rules said land) or "interrupted"."""

    # ------------------------------------------------------------- the vehicle

    def take_off(self, timeout_s: float = 30.0) -> None:
        """Load the compiled kernels, then take the own vehicle over (`NodeVehicle`)."""
        self._warm()  # before the vehicle is ours: nothing heartbeats to it while this runs
        self.vehicle.take_off(timeout_s)
        self.fleet = self.vehicle.fleet

    def _warm(self) -> None:
        """Run one observation, decision and velocity command (at the launch position) before
        the vehicle is taken over: the compiled kernels they call load (or compile) now — not
        in the first slot, where a second's stall costs the setpoint stream its schedule, nor
        after the take-over, where seconds without a heartbeat trip the vehicle's GCS
        failsafe (16 nodes loading at once did: two vehicles went RTL before the start)."""
        a = self.agent
        pos, vel = self.world.pos_enu_m[self.i].copy(), np.zeros(3)
        view = a.observe(0.0, pos, vel)
        _, control = self.decider.act(view.obs, view.mask)
        self.vehicle.velocity(control[:2], pos)
        a.view = None

    def _heard(self) -> tuple[list[int], np.ndarray, np.ndarray]:
        """The neighbours heard lately, and where they are now (their beacons, extrapolated)."""
        now = self.clock.now()
        fresh = [b for b in self.agent.beacons.values() if now - b.time_s <= TRAFFIC_S]
        if not fresh:
            return [], np.zeros((0, 3)), np.zeros((0, 3))
        pos = np.array([b.pos_enu_m for b in fresh], dtype=float)
        vel = np.array([b.vel_enu_mps for b in fresh], dtype=float)
        age = np.array([max(now - b.time_s, 0.0) for b in fresh])
        return [b.node for b in fresh], pos + vel * age[:, None], vel

    def _traffic(self) -> tuple[np.ndarray, np.ndarray]:
        _, pos, vel = self._heard()
        return pos, vel

    def _near(self, pos: np.ndarray) -> tuple[int, ...]:
        """Neighbours that could come within d_min before the next slot beacon: heard within
        d_min + 2 v_max Δt (both closing at v_max for a slot)."""
        fc = self.sc.flight
        reach = fc.d_min_m + 2.0 * fc.v_max_mps * self.dt
        nodes, t_pos, _ = self._heard()
        d = np.linalg.norm(t_pos - pos, axis=1)
        return tuple(n for n, x in zip(nodes, d, strict=True) if x <= reach)

    def _own(self) -> tuple[np.ndarray, np.ndarray]:
        return self.vehicle.own()

    # ------------------------------------------------------------- events

    def _push(self, at_s: float, kind: str, item: Any = None) -> None:
        self.push(at_s, kind, item=item)

    def _take(self, outs: list) -> None:
        """Route the agent's outputs now (`Runtime.take`)."""
        self.take(self.i, outs, self.clock.now())

    def send(self, node: int, o: Send) -> None:
        host, port = self.cfg.mesh
        for m in frames(self.mod, o.msg):
            self.endpoint.send(m, (host, port + 1 + o.to))
            self.sent += 1

    def outcome(self, node: int, o: Outcome) -> None:
        self.outcomes.append(o)

    def commit(self, node: int, c: Commit) -> None:
        if self.consensus is not None:
            self.consensus.sign(commitment_of(self.cfg.seed, c, self._slot_of))

    def record(self, node: int, r: Record, now: float) -> None:
        if self.consensus is not None:
            self.consensus.sign(record_of(self.cfg.seed, r, now, self._slot_of))

    def spent(self, node: int, s: Spent) -> None:
        self.spent_energy.append(s)

    def _slot_of(self, t_s: float) -> int:
        return int(t_s // self.dt + 1e-9)

    def _beacon(self, ev: Event, now: float) -> None:
        """After the last slot: beacons only, a slot apart, while tasks settle and ledgers
        catch up."""
        pos, vel = self._own()
        self._take(self.agent.beacon(now, pos, vel))
        self._push(now + self.dt, "beacon")

    def _traffic_beacon(self, ev: Event, now: float) -> None:
        """Every `TRAFFIC_BEACON_S` between slot beacons: to the neighbours that could close
        within d_min before the next slot beacon."""
        pos, vel = self._own()
        near = self._near(pos)
        on_slot = abs(ev.item / self.dt - round(ev.item / self.dt)) < 1e-6
        if near and not on_slot:  # a slot's own beacon goes to everyone
            self._take(self.agent.beacon(now, pos, vel, near))
        self._push(ev.item + TRAFFIC_BEACON_S, "traffic", ev.item + TRAFFIC_BEACON_S)

    def _slot(self, k: int, now: float) -> None:
        pos, vel = self._own()
        if self.first_slot is None:
            self.first_slot = k
            self.fleet.restart_setpoint_count()  # the rate counts from the first slot
        if k > 0:
            self.prop_speed[k - 1] = float(np.hypot(vel[0], vel[1]))
        self._take(self.agent.start_slot(k, now, pos, vel))
        self._push(k * self.dt + DECISION_LAG_S, "decide", k)
        if k + 1 < self.slots:
            self._push((k + 1) * self.dt, "slot", k + 1)
        else:  # after the last slot: beacons only, while tasks settle and ledgers catch up
            self._push((k + 1) * self.dt, "beacon")

    def _decide(self, k: int, now: float) -> None:
        a = self.agent
        pos, vel = self._own()
        if a.reputation is not None:
            self.seen_rep[k] = [round(float(x), 6) for x in a.reputation()]
        view = a.observe(now, pos, vel)
        self.lateness["decide"].append(now - (k * self.dt + DECISION_LAG_S))
        self.lateness["neighbours"].append(len(view.neighbours))
        target, control = self.decider.act(view.obs, view.mask)
        problem = check_bounds(control, a.ctrl_low, a.ctrl_high)
        self.vehicle.monitor.output(problem, now)
        if problem is not None:  # the slot's tasks computed here, the vehicle held
            target, control = 0, hold_station(a.ctrl_high)
        self._take(a.act(target, control, now))
        if self.vehicle.monitor.action() != FLY:
            return
        assert self.fleet is not None
        self.fleet.command(self.vehicle.velocity(a.velocity, pos))

    def _round(self, r: int, now: float) -> None:
        """Consensus round r begins (every block interval, on the swarm clock)."""
        assert self.consensus is not None
        self.rounds = r + 1
        pos, vel = self._own()
        self._take(self.consensus.start_round(r, now, pos, float(np.hypot(vel[0], vel[1]))))
        nxt = (r + 2) * self.sc.trust.block_interval_s
        if nxt <= self.slots * self.dt + 1e-9:
            self._push(nxt, "round", r + 1)

    def _schedule(self, now: float) -> None:
        """The first events: slot 0 and round 0 (a node that starts late joins at the next
        slot and the next round)."""
        k = max(0, math.ceil(now / self.dt - 1e-9))
        if k < self.slots:
            self._push(k * self.dt, "slot", k)
            t = k * self.dt + TRAFFIC_BEACON_S
            self._push(t, "traffic", t)
        bi = self.sc.trust.block_interval_s
        r = max(0, math.ceil(now / bi - 1e-9) - 1)
        if self.consensus is not None and (r + 1) * bi <= self.slots * self.dt + 1e-9:
            self._push((r + 1) * bi, "round", r)

    # ------------------------------------------------------------- the loop

    def run(self, stop=lambda: False) -> None:
        """From the swarm clock's start (waiting for it) to `drain_s` after the last slot."""
        f = self.fleet
        assert f is not None, "take_off() first"
        end = self.slots * self.dt + self.cfg.drain_s
        last_hello = -math.inf
        self._schedule(max(self.clock.now(), 0.0))
        self.wall0 = heard = time.monotonic()
        while True:
            if stop():
                self.end = "interrupted"
                break
            now = self.clock.now()
            if now >= end:
                break
            if time.monotonic() - last_hello >= HELLO_S:
                hello(self.mod, self.endpoint, self.cfg.mesh)
                last_hello = time.monotonic()
            if f.poll():
                heard = time.monotonic()
            if self.vehicle.faults(time.monotonic() - heard) == LAND:
                self.end = "fault"
                break
            if f.tick():  # the closest neighbour, measured where a setpoint is shaped
                self.vehicle.separation()
            for m, _ in self.endpoint.receive(self._wait_s(now)):
                msg = self.inbox.take(m, self.clock.now())
                self.uploads += isinstance(msg, TaskUpload)
                if isinstance(msg, Beacon) and msg.time_s <= self.agent.slot * self.dt + 0.25:
                    self.lateness["beacon"].append(self.clock.now() - self.agent.slot * self.dt)
                if msg is not None:
                    self._take(self.agent.on_message(msg, self.clock.now()))
            self.run_due(self.clock.now())
        self.wall_s = time.monotonic() - self.wall0

    def _wait_s(self, now: float) -> float:
        """Wall seconds the loop may sleep on its socket: until the next event or setpoint."""
        assert self.fleet is not None
        nxt = now + self.fleet.period_s
        at = self.events.next_at()
        if at is not None:
            nxt = min(nxt, at)
        return min(max(self.clock.wall_s(nxt - now), 0.0), 0.02)

    def leave(self, timeout_s: float = 120.0) -> bool:
        """Land the vehicle as `--on-exit` says (after a fault: land where it is, as `fly`);
        False where it did not confirm."""
        how = "land" if self.end == "fault" else self.cfg.on_exit
        return self.vehicle.leave(how, timeout_s)

    def close(self) -> None:
        if self.agent.replica is not None:
            self.agent.replica.close()
        self.endpoint.close()
        self.vehicle.close()

    # ------------------------------------------------------------- what it measured

    def report(self) -> dict:
        """What this node measured (`node_report`)."""
        return node_report(self)


def node_report(n: Node) -> dict:
    """A node's report (JSON): its tasks and what became of them, its flight and links, and
    with the chain its ledger and consensus figures (`swarm.composed.merge` reads it)."""
    return {**_tasks(n), **_flight(n), **_chain(n)}


def _tasks(n: Node) -> dict[str, Any]:
    a = n.agent
    return {
        "node": n.i,
        "role": ["honest", "byzantine", "selfish"][int(n.world.adversaries.role[n.i])],
        "slots": n.slots,
        "slot_s": n.dt,
        "tasks": len(n.outcomes),
        "uploads": n.uploads,
        "unsettled": len(a.offload.pending),
        "first_slot": n.first_slot,
        "completed": sum(o.ok for o in n.outcomes),
        "outcomes": [
            [
                o.task.task,
                o.task.slot_start_s,
                o.task.cycles,
                o.provider,
                o.target,
                bool(o.ok),
                o.delay_s,
                o.energy_j,
            ]
            for o in n.outcomes
        ],  # fmt: skip
        "spent": [
            [s.energy_j, s.cycles, *(s.task if s.task is not None else (-1, -1))]
            for s in n.spent_energy
        ],
        "speed_mps": {str(k): v for k, v in sorted(n.prop_speed.items())},
        "reputation_seen": {str(k): v for k, v in sorted(n.seen_rep.items())},
        "invalid_actions": a.invalid_actions,
        "fake_jobs": a.fake_jobs,
    }


def _flight(n: Node) -> dict[str, Any]:
    f, e, v = n.fleet, n.endpoint, n.vehicle
    dropped = e.gate.dropped | e.dropped | n.inbox.refused
    return {
        "frames_sent": n.sent,
        "dropped_frames": {k: v for k, v in dropped.items() if v},
        "min_separation_m": None if math.isinf(v.min_sep_m) else round(v.min_sep_m, 2),
        "setpoint_hz": None if f is None else float(f.setpoint_hz()[0]),
        "vehicle_faults": [] if f is None else list(f.watch.faults),
        "faults": v.monitor.faults,
        "end": n.end,
        "wall_s": getattr(n, "wall_s", 0.0),
        "cpu_s": round(time.process_time(), 2),
        "timing": {
            k: {"mean": float(np.mean(v)), "max": float(np.max(v))} if v else None
            for k, v in n.lateness.items()
        },
    }


def _chain(n: Node) -> dict[str, Any]:
    r, c = n.agent.replica, n.consensus
    if r is None or c is None:
        return {}
    st = c.stats
    return {
        "ledger_head": r.head.as_dict(),
        "ledger_blocks": r.height,
        "reputation": [round(float(x), 6) for x in r.score],
        "ledger_sync": dict(r.stats + r.refused),
        "forges": bool(n.world.adversaries.role[n.i] == BYZANTINE),
        "consensus": {
            "msgs": st.msgs,
            "bytes": st.bytes,
            "view_changes": st.view_changes,
            "validated": st.validated,
            "energy_j": st.energy_j,
            "t_bc_s_last": c.t_bc_s,
            "rounds": n.rounds,
            "chain_height": c.first.get(n.rounds, -1),
        },
    }


__all__ = ["Node", "NodeConfig", "OneRow", "node_report"]
