"""The lockstep swarm's time (`swarm.driver.Swarm`): one event loop in simulation time over
every agent, the medium, the ground devices and the vehicles.

Each setpoint period (1/10 s) the loop advances the vehicles one step on the lockstep clock,
reads their telemetry and streams the agents' velocities; between steps it runs the events
due — the agents' frames and timers, the ground devices' uploads, and each slot's phases:
at its start the agents beacon, `DECISION_LAG_S` later every agent observes, the scheme acts
on all rows at once and the agents apply their decisions, and at its end the tally and the
chain take the slot. With the real chain engine a "round" event every block interval starts
each node's round. After the last slot it drains: beacons go on while tasks settle and honest
ledgers catch up.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from skyfleet.flight.guidance import velocity_command
from skyfleet.swarm.agent import DECISION_LAG_S
from skyfleet.swarm.events import Event, Runtime
from skyfleet.swarm.offload import Commit, Outcome, Record, Send, Spent
from skyfleet.swarm.wire import TaskUpload, encode, frames

if TYPE_CHECKING:
    from skyfleet.swarm.driver import Swarm


class LockstepLoop(Runtime):
    """The event loop of one lockstep run over the parts `swarm` holds (see the module
    docstring); `run` runs it to the end of the drain."""

    def __init__(self, swarm: Swarm) -> None:
        super().__init__()
        self.s = swarm
        self.now = 0.0
        """Sim time of the swarm, s (the vehicles' clock runs `swarm.t0_sim` ahead)."""
        self._rounds = 0
        """Consensus rounds started (with consensus by the agents)."""
        self._uploading = 0
        self._finished: list[Outcome] = []
        """Outcomes since the last slot's end (kept for the recording only)."""
        self.handlers = {
            "send": lambda ev, _: self.send(ev.node, ev.item),
            "upload": self._upload,
            "timer": self._timer,
            "slot": lambda ev, _: self._slot_start(ev.item),
            "decide": lambda ev, _: self._decide(ev.item),
            "slot_end": lambda ev, _: self._slot_end(ev.item),
            "keepalive": lambda ev, _: self._keepalive(ev.item),
            "round": lambda ev, _: self._round(ev.item),
        }

    def run(self) -> None:
        self._loop()

    def _each(self, cmd: str, args: Callable[[int], tuple]) -> list:
        """Every agent's answer to its method `cmd`, called with `args(i)`."""
        s = self.s
        return [getattr(a, cmd)(*args(i)) for i, a in enumerate(s.agents)]

    def _round(self, r: int) -> None:
        """Consensus round r begins at every node (every block interval)."""
        s = self.s
        self._rounds = r + 1
        pos = s.fleet.pos_enu_m.copy()
        speed = np.linalg.norm(s.fleet.vel_enu_mps[:, :2], axis=1)
        outs = [
            a.consensus.start_round(r, self.now, pos[i], speed[i])
            if a.consensus is not None
            else []
            for i, a in enumerate(s.agents)
        ]
        for i, o in enumerate(outs):
            self._take(i, o)
        nxt = (r + 2) * s.sc.trust.block_interval_s
        if nxt <= s.slots * s.dt + 1e-9:
            self.push(nxt, "round", -1, r + 1)

    def _honest_nodes(self) -> list:
        s = self.s
        return [
            a.consensus for a in s.agents if a.consensus is not None and not a.consensus.byzantine
        ]

    def chain_height(self) -> int:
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
        want = self.chain_height()
        return want < 0 or any(c.replica.height < want for c in nodes)

    def _take(self, node: int, outs: list) -> None:
        """Route an agent's outputs now (`Runtime.take`): frames, timers, and what the driver
        measures."""
        self.take(node, outs, self.now)

    def send(self, node: int, o: Send) -> None:
        s = self.s
        for m in frames(s.mod, o.msg):
            s.endpoints[node].send(m, s.ports[o.to])

    def outcome(self, node: int, o: Outcome) -> None:
        s = self.s
        s.tally.outcome(o)
        if s.recording is not None:
            self._finished.append(o)

    def record(self, node: int, r: Record, now: float) -> None:
        s = self.s
        s.chain.record(r, now)

    def commit(self, node: int, c: Commit) -> None:
        s = self.s
        s.chain.commit(c)

    def spent(self, node: int, sp: Spent) -> None:
        self.s.tally.spent(node, sp.energy_j, sp.cycles, sp.task)

    def _slot_start(self, k: int) -> None:
        s = self.s
        pos, vel = s.fleet.pos_enu_m.copy(), s.fleet.vel_enu_mps.copy()
        s.tally.reputation[k] = np.array(s.chain.score[: s.n], copy=True)
        for i, o in enumerate(self._each("start_slot", lambda i: (k, self.now, pos[i], vel[i]))):
            self._take(i, o)
        for up in s.ground.slot(k, pos):  # signed when sent, so stamps rise in send order
            self.push(up.arrive_s, "upload", up.task.requester, TaskUpload(up.task, up.device))
            self._uploading += 1
        self.push((k + 1) * s.dt, "slot_end", -1, k)
        self.push(k * s.dt + DECISION_LAG_S, "decide", -1, k)

    def _decide(self, k: int) -> None:
        s = self.s
        pos, vel = s.fleet.pos_enu_m, s.fleet.vel_enu_mps
        views = self._each("observe", lambda i: (self.now, pos[i], vel[i]))
        obs = np.stack([v.obs for v in views])
        mask = np.stack([v.mask for v in views])
        target, control = s.scheme.act(obs, mask)
        acts = self._each("act", lambda i: (int(target[i]), np.asarray(control[i]), self.now))
        for i, o in enumerate(acts):
            self._take(i, o)
        vel_cmd = np.zeros((s.n, 3))
        fc = s.sc.flight
        vel_cmd[:, :2] = velocity_command(
            fc.trajectory,
            np.stack([a.velocity for a in s.agents]),
            pos[:, :2],
            s._stations,
            fc.v_max_mps,
            s._orbit_limit,
            s.dt,  # one command per slot
        )
        s.fleet.command(vel_cmd)

    def _slot_end(self, k: int) -> None:
        s = self.s
        speed = np.linalg.norm(s.fleet.vel_enu_mps[:, :2], axis=1)
        s.tally.flight(k, speed, s.dt)
        tick = s.chain.advance((k + 1) * s.dt, s.fleet.pos_enu_m.copy(), speed)
        if tick.blocks or tick.msgs:
            s.tally.chain(tick)
        if s.recording is not None:
            done, self._finished = self._finished, []
            s.recording.slot(k, tick, done)
        if k + 1 < s.slots:
            self.push((k + 1) * s.dt, "slot", -1, k + 1)
        else:
            self.push((k + 1) * s.dt, "keepalive", -1, k + 1)

    def _keepalive(self, k: int) -> None:
        """After the last slot, while tasks settle or ledgers catch up: beacons only."""
        s = self.s
        pos, vel = s.fleet.pos_enu_m.copy(), s.fleet.vel_enu_mps.copy()
        for i, o in enumerate(self._each("beacon", lambda i: (self.now, pos[i], vel[i]))):
            self._take(i, o)
        self.push((k + 1) * s.dt, "keepalive", -1, k + 1)

    def _deliver(self) -> None:
        """Frames due at the router go out; every agent takes what reached it."""
        s = self.s
        s.router.flush()
        for i, ep in enumerate(s.endpoints):
            for m, _addr in ep.receive(0.0):
                msg = s.inboxes[i].take(m, self.now)
                if msg is not None:
                    self._take(i, s.agents[i].on_message(msg, self.now))
        s.router.poll(0.0)

    def _timer(self, ev: Event, _now: float) -> None:
        s = self.s
        self._take(ev.node, s.agents[ev.node].on_timer(ev.item, self.now))

    def _upload(self, ev: Event, _now: float) -> None:
        """A ground device's upload completes: the gateway's signed SKY_TASK enters the medium."""
        s = self.s
        self._uploading -= 1
        frame = s.ground_signer.pack(encode(s.mod, ev.item))
        s.router.inject(ev.node, frame, self.now)

    def _next_time(self, tick_s: float) -> float:
        s = self.s
        t = tick_s
        at = self.events.next_at()
        if at is not None:
            t = min(t, at)
        due = s.router.next_due()
        if due is not None:
            t = min(t, due)
        return max(t, self.now)

    def _pace(self, t_s: float) -> None:
        s = self.s
        if s.run_spec.speedup and not s.run_spec.connect:  # a WallClock paces itself
            wait = s._wall0 + t_s / s.run_spec.speedup - time.monotonic()
            if wait > 0:
                time.sleep(wait)

    def _pending(self) -> int:
        """Tasks not settled yet: at an agent, or still on their way up from the ground."""
        s = self.s
        return self._uploading + sum(len(a.offload.pending) for a in s.agents)

    def _loop(self) -> None:
        """Run the slots, then drain: tasks released in the last slots run to their outcome
        (no new tasks, at most T^max + a retry past the end), as the fast path settles every
        task of a slot in that slot, and every honest node's ledger catches up with the
        chain (beacons go on each slot)."""
        s = self.s
        end = s.slots * s.dt
        drain_end = end + 60.0  # a task in a deep fade may take many seconds to upload
        tick = s.fleet.period_s
        next_tick = tick
        self.push(0.0, "slot", -1, 0)
        if s.by_agents and s.sc.trust.block_interval_s <= end + 1e-9:
            self.push(s.sc.trust.block_interval_s, "round", -1, 0)
        while self.now < end - 1e-9 or (
            (self._pending() or self._behind()) and self.now < drain_end
        ):
            t = self._next_time(next_tick)
            self._pace(t)
            if t >= next_tick - 1e-9:  # the vehicles' clock runs t0_sim ahead of the swarm's
                s.drv.step(s.t0_sim + next_tick - s.drv.slowest())
                self.now = next_tick
                s.fleet.poll()
                s.fleet.tick()
                next_tick += tick
                if s.run_spec.on_progress:
                    s.run_spec.on_progress(self.now)
            else:
                self.now = t
            self._deliver()
            self.run_due(self.now, after=self._deliver, slack_s=1e-12)


__all__ = ["LockstepLoop"]
