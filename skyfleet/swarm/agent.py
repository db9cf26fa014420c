"""One aircraft's agent in the SIL swarm: beacons in, a neighbour table, the observation, the
decision applied to its offload protocol and its vehicle.

Each slot k (start t0 = k·Δt) the agent

1. **beacons** its state (`wire.Beacon`: telemetry position and velocity, backlog, f^max,
   f_alloc) to every other aircraft — the medium delivers it where the geometry allows;
2. **observes**, `DECISION_LAG_S` after t0: the K nearest aircraft whose beacons of this slot
   arrived and lie within A2A range fill the neighbour slots, the tasks the ground uploaded to
   it so far make the batch summary, and `lacnet.observe.observe` — the function the fast
   path's env calls — turns that table into the observation vector and mask;
3. **acts** on the scheme's decision (the driver calls the scheme on every agent's row at once,
   as the fast path does): the target slot names the provider of all of its tasks of the slot
   (tasks that arrive later follow the same decision), P_tx and f_alloc are clipped to their
   bounds — all by the fast path's own `lacnet.slot.decide` on one row — and the velocity goes
   to the vehicle.

The link rate of a neighbour slot is the Shannon rate at P_max over the mean A2A gain at the
beacon's distance (the agent cannot know the fading draw the fast path's env sees); a task's
transmission time is its bits over that rate at the chosen P_tx. Reputations are observed only
where the scheme runs with the chain (`reputation()` returns the node's view of them: with the
real chain engine, those of its own ledger, `replica`, which it keeps in sync with its
neighbours' through the heights in their beacons).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from skyfleet.comms import channel
from skyfleet.config import Scenario
from skyfleet.lacnet.adversaries import BYZANTINE, HONEST, SELFISH
from skyfleet.lacnet.observe import (
    Neighbour,
    ObsLayout,
    Scales,
    batch_summary,
    observe,
    table_for_one,
)
from skyfleet.lacnet.slot import control_bounds, decide
from skyfleet.lacnet.tasks import draw_tasks
from skyfleet.lacnet.world import World
from skyfleet.swarm.consensus import CheckpointVote, ConsensusNode, OrderVote, TxOffer
from skyfleet.swarm.offload import Behaviour, OffloadNode, Request, Send, Task
from skyfleet.swarm.replica import BlockOffer, LedgerReplica, SyncRequest
from skyfleet.swarm.wire import Beacon, TaskUpload
from skyfleet.trust.pbft import Decided, NewView, PrePrepare, ViewChange, Vote

CONSENSUS = (TxOffer, OrderVote, CheckpointVote, PrePrepare, Vote, ViewChange, NewView, Decided)
"""Messages for the node's consensus replica."""

FAKE_TASK_BASE = 1 << 30
"""Task ids of a DoS attacker's fake requests start here (its real ones count from 0)."""

DECISION_LAG_S = 0.1
"""An agent decides this long after the slot starts: the slot's beacons and most of its task
uploads have arrived by then (a deviation from the fast path, which decides at the start)."""


@dataclass(frozen=True)
class NodeSpec:
    node: int
    cpu_max_hz: float
    behaviour: Behaviour = field(default_factory=Behaviour)
    malicious: bool = False


@dataclass(frozen=True)
class View:
    """What the agent decided on: its observation row, mask and the nodes behind its slots."""

    obs: np.ndarray
    mask: np.ndarray
    neighbours: tuple[int, ...]
    distances_m: tuple[float, ...]


class Agent:
    """One aircraft's agent (see the module docstring); time is simulation time, in seconds."""

    def __init__(
        self,
        spec: NodeSpec,
        scenario: Scenario,
        nodes: tuple[int, ...],
        reputation: Callable[[], np.ndarray] | None = None,
    ) -> None:
        self.spec, self.sc = spec, scenario
        self.node = spec.node
        self.others = tuple(n for n in nodes if n != spec.node)
        self.layout = ObsLayout(scenario.comms.neighbor_slots)
        self.scales = Scales.for_scenario(scenario)
        self.reputation = reputation
        self.chan = channel.A2AChannel(scenario.comms)
        self.offload = OffloadNode(
            spec.node,
            cpu_max_hz=spec.cpu_max_hz,
            kappa=scenario.tasks.kappa,
            f_alloc_hz=spec.cpu_max_hz,
            behaviour=spec.behaviour,
        )
        cpu = np.array([spec.cpu_max_hz])
        low, high = control_bounds(scenario, scenario.tasks.f_alloc_min_fraction * cpu, cpu)
        self.ctrl_low, self.ctrl_high = low[0], high[0]
        self._identities = np.arange(scenario.n_uav)
        self.beacons: dict[int, Beacon] = {}
        self.slot = -1
        self.slot_start_s = 0.0
        self.uploads: list[TaskUpload] = []
        self.upload_s: list[float] = []
        self.provider: int | None = None
        self.p_tx_w = self.offload.p_tx_w = scenario.comms.p_tx_max_w
        self.velocity = np.zeros(2)
        self.view: View | None = None
        self.beacon_window_s = 0.0
        """How much older than the slot's start a neighbour's last beacon may be and still
        fill a neighbour slot (0: only this slot's, as in the fast path; a node on a real
        network, whose peers' beacons can arrive after its decision, takes the last slot's)."""
        self.invalid_actions = 0
        self.fake_jobs = 0
        self._fake_id = 0
        self.replica: LedgerReplica | None = None
        """The node's own ledger (with the real chain engine; see `swarm.replica`)."""
        self.consensus: ConsensusNode | None = None
        """The node's own SS-PBFT replica (with the real chain engine; `swarm.consensus`)."""

    # ------------------------------------------------------------- per slot

    def start_slot(self, k: int, now_s: float, pos, vel) -> list[Send]:
        """Slot k begins: forget the last decision and beacon the own state to everyone.
        Tasks that arrived while no decision was in force (before this agent's first slot)
        wait for this slot's decision."""
        self.slot, self.slot_start_s = k, now_s
        if self.provider is not None:
            self.uploads, self.upload_s = [], []
        self.provider = None
        return self.beacon(now_s, pos, vel)

    def beacon(self, now_s: float, pos, vel, to: tuple[int, ...] | None = None) -> list[Send]:
        """The own state (and ledger height) to every other aircraft (or to those of `to`)."""
        b = Beacon(
            node=self.node,
            time_s=now_s,
            pos_enu_m=tuple(float(x) for x in pos),
            vel_enu_mps=tuple(float(x) for x in vel),
            backlog_s=max(self.offload.busy_until_s - now_s, 0.0),
            cpu_max_hz=self.spec.cpu_max_hz,
            f_alloc_hz=self.offload.f_alloc_hz,
            height=0 if self.replica is None else self.replica.height,
        )
        return [Send(n, b, now_s) for n in (self.others if to is None else to)]

    def observe(self, now_s: float, pos, vel) -> View:
        """The observation row of this slot from the beacons and uploads received so far."""
        k, own = self.layout.k, np.asarray(pos, float)
        rep = self.reputation() if self.reputation is not None else None
        t0 = self.slot * self.sc.sim.slot_s  # the slot's own start: every node's clock reads
        # it a little differently, so a beacon of this slot may be stamped before this node
        # began it
        fresh = [b for b in self.beacons.values() if b.time_s >= t0 - self.beacon_window_s - 1e-9]
        dist = [float(np.linalg.norm(np.subtract(b.pos_enu_m, own))) for b in fresh]
        near = sorted(
            (d, b.node, b)
            for d, b in zip(dist, fresh, strict=True)
            if d <= self.chan.cfg.a2a_range_m
        )[:k]
        nbrs = [
            Neighbour(
                pos_enu_m=b.pos_enu_m,
                rate_bps=self.rate_bps(d, self.sc.comms.p_tx_max_w),
                backlog_s=max(b.backlog_s - (now_s - b.time_s), 0.0),
                cpu_max_hz=b.cpu_max_hz,
                reputation=0.0 if rep is None else float(rep[b.node]),
                f_alloc_hz=b.f_alloc_hz,
            )
            for d, _, b in near
        ]
        table = table_for_one(
            k,
            own,
            np.asarray(vel, float),
            self.spec.cpu_max_hz,
            max(self.offload.busy_until_s - self.slot_start_s, 0.0),
            self.offload.f_alloc_hz,
            0.0 if rep is None else float(rep[self.node]),
            self._batch(),
            nbrs,
        )
        obs, mask = observe(self.layout, self.scales, table)
        self.view = View(
            obs[0], mask[0], tuple(n for _, n, _ in near), tuple(d for d, _, _ in near)
        )
        return self.view

    def _batch(self):
        ups = self.uploads
        t = [u.task for u in ups]
        return batch_summary(
            np.zeros(len(t), dtype=np.int64),
            np.array([x.data_bits for x in t]),
            np.array([x.cycles for x in t]),
            np.array([x.deadline_s - x.slot_start_s for x in t]),
            np.array(self.upload_s),
            1,
            self.sc.tasks.deadline_max_s,
        )

    def act(self, target: int, control: np.ndarray, now_s: float) -> list:
        """Apply the scheme's decision for this slot; submits the tasks received so far."""
        view = self.view
        assert view is not None, "act() before observe()"
        k = self.layout.k
        nbr = np.full((1, k), -1, dtype=np.int64)
        nbr[0, : len(view.neighbours)] = view.neighbours
        d = decide(
            np.array([target]),
            np.asarray(control, float)[None, :],
            self.ctrl_low,
            self.ctrl_high,
            view.mask[None, :],
            nbr,
            self._identities,
            own_id=np.array([self.node]),
        )  # the fast path's own decoding of the hybrid action, on one row
        self.invalid_actions += int(d.n_invalid.sum())
        self.velocity = d.v_xy_mps[0].copy()
        self.p_tx_w = self.offload.p_tx_w = float(d.p_tx_w[0])
        self.offload.f_alloc_hz = float(d.f_alloc_hz[0])
        self.provider = int(d.provider[0])
        self._distance = dict(zip(view.neighbours, view.distances_m, strict=True)).get(
            self.provider, 0.0
        )
        out: list = []
        for u in self.uploads:
            out += self._submit(u, now_s)
        return out + self._flood(now_s)

    def _flood(self, now_s: float) -> list[Send]:
        """A DoS attacker's fake requests of this slot, at its most reputable neighbour (as
        the fast path's `dos_counts`: Poisson(dos_per_slot) tasks drawn like real ones; the
        attacker ignores whatever comes back)."""
        b, view = self.spec.behaviour, self.view
        if not b.dos_per_slot or view is None or not view.neighbours or not b.attacking(now_s):
            return []
        rng = self.offload.rng
        count = int(rng.poisson(b.dos_per_slot))
        if count == 0:
            return []
        rep = self.reputation() if self.reputation is not None else None
        victim = max(view.neighbours, key=lambda j: (0.0 if rep is None else rep[j], -j))
        fake = draw_tasks(self.sc.tasks, count, rng)
        out = []
        for j in range(count):
            self._fake_id += 1
            task = Task(
                task=FAKE_TASK_BASE + self._fake_id,
                requester=self.node,
                data_bits=float(fake.data_bits[j]),
                cycles=float(fake.cycles[j]),
                slot_start_s=self.slot_start_s,
                deadline_s=self.slot_start_s + float(fake.deadline_s[j]),
            )
            out.append(Send(victim, Request(task, victim), now_s))
        self.fake_jobs += count
        return out

    def _submit(self, u: TaskUpload, now_s: float) -> list:
        assert self.provider is not None
        tx_s = 0.0
        if self.provider != self.node:
            tx_s = u.task.data_bits / max(self.rate_bps(self._distance, self.p_tx_w), 1.0)
        return self.offload.submit(u.task, self.provider, now_s, tx_s, self.p_tx_w)

    def rate_bps(self, dist_m: float, p_tx_w: float) -> float:
        """Shannon rate over the mean A2A gain at `dist_m` with power `p_tx_w`."""
        g = self.chan.mean_gain_lin(np.array([max(dist_m, 1.0)]))[0]
        c = self.sc.comms
        return float(channel.shannon_rate_bps(c.bandwidth_hz, p_tx_w, g, self.chan.noise_w))

    # ------------------------------------------------------------- messages and timers

    def on_message(self, msg, now_s: float) -> list:
        if isinstance(msg, Beacon):
            if msg.node == self.node:
                return []
            self.beacons[msg.node] = msg
            return [] if self.replica is None else self.replica.heard(msg.node, msg.height, now_s)
        if isinstance(msg, CONSENSUS):
            if self.consensus is None:
                return []
            return self.consensus.on_message(msg, now_s) + self.consensus.appended(now_s)
        if isinstance(msg, SyncRequest | BlockOffer):
            if self.replica is None:
                return []
            if isinstance(msg, SyncRequest):
                return self.replica.on_request(msg, now_s)
            out = self.replica.on_block(msg, now_s)
            return out if self.consensus is None else out + self.consensus.appended(now_s)
        if isinstance(msg, TaskUpload):
            if msg.task.requester != self.node:
                return []
            self.uploads.append(msg)
            self.upload_s.append(now_s - msg.task.slot_start_s)
            return self._submit(msg, now_s) if self.provider is not None else []
        return self.offload.on_message(msg, now_s)

    def on_timer(self, key: tuple, now_s: float) -> list:
        if key[0] in ("pbft", "propose", "order"):
            if self.consensus is None:
                return []
            return self.consensus.on_timer(key, now_s) + self.consensus.appended(now_s)
        return self.offload.on_timer(key, now_s)


@dataclass
class SchemeView:
    """What a scheme's `reset` reads of an env, for the swarm's N agents."""

    n: int
    k: int
    layout: Any
    scales: Any
    control_low: np.ndarray
    control_high: np.ndarray
    scenario: Scenario

    @classmethod
    def of(cls, agents: list[Agent], sc: Scenario) -> SchemeView:
        a = agents[0]
        return cls(
            n=len(agents),
            k=a.layout.k,
            layout=a.layout,
            scales=a.scales,
            control_low=np.stack([x.ctrl_low for x in agents]),
            control_high=np.stack([x.ctrl_high for x in agents]),
            scenario=sc,
        )


def make_agent(
    world: World, sc: Scenario, seed: int, i: int, reputation: Callable[[], np.ndarray] | None
) -> Agent:
    """Agent `i` of the scenario on `world`'s hardware, its adversary acting as in the fast
    path (Byzantine: p_drop / p_tamper per task; selfish: a CPU share; both without admission
    control, on the scenario's on-off schedule), drawing its choices from its own stream of
    `seed`."""
    adv, acfg, dt = world.adversaries, sc.adversary, sc.sim.slot_s

    def attacking(t_s: float) -> bool:
        return adv.attacking(int(t_s // dt + 1e-9))

    role = int(adv.role[i])
    beh = Behaviour()
    if role == BYZANTINE:
        beh = Behaviour(acfg.p_drop, acfg.p_tamper, 1.0, False, attacking, acfg.dos_tasks_per_slot)
    elif role == SELFISH:
        beh = Behaviour(0.0, 0.0, acfg.selfish_cpu_fraction, False, attacking)
    spec = NodeSpec(i, float(world.hardware.cpu_max_hz[i]), beh, role != HONEST)
    a = Agent(spec, sc, tuple(range(sc.n_uav)), reputation)
    a.offload.rng = np.random.default_rng(np.random.SeedSequence([seed, 0xBE4, i]))
    return a


def make_agents(
    world: World, sc: Scenario, seed: int, reputation: Callable[[], np.ndarray] | None
) -> list[Agent]:
    """The scenario's N agents (`make_agent`)."""
    return [make_agent(world, sc, seed, i, reputation) for i in range(sc.n_uav)]


__all__ = [
    "DECISION_LAG_S",
    "Agent",
    "NodeSpec",
    "SchemeView",
    "View",
    "make_agent",
    "make_agents",
]
