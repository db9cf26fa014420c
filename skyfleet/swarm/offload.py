"""One aircraft's side of the offload protocol, as a sans-IO state machine.

Messages and time in, messages, timers and outcomes out — the same rules the fast path
(`skyfleet.lacnet.env`, `lacnet.offloading.schedule_fifo`) applies to a whole slot at once,
applied here one message at a time:

* **requester**: a task homed on this aircraft goes to the target the actor chose. Offloaded,
  its input is on the air for `tx_s` (bits / link rate, charged P_tx·tx_s), then a `Request`
  leaves; kept, it joins the own CPU's FIFO queue.
* **provider**: on a `Request` an honest provider runs admission control — it accepts only
  what its FIFO queue finishes by the deadline at its allocated f — and otherwise declines;
  a declined task joins the requester's own queue `DECLINE_NOTICE_S` later. An accepted task
  runs in FIFO order at f_alloc (times the selfish CPU fraction) and its `Result` carries the
  hash of the result. Adversaries act on accepted tasks as in the fast path (`Behaviour`):
  a drop never answers, a tamper answers at once with a wrong hash, a selfish node runs the
  task on a fraction of its CPU.
* **outcome**: a correct result by the deadline completes the task; a wrong hash (seen when it
  arrives) or no result by the deadline fails it, and the requester recomputes it itself at
  full CPU — charged, not queued (the fast path's failure rule). Every offload that was
  accepted ends in a `Record` for the chain: what the requester saw.

Result hashes: a task's correct result is SHA-256("skyfleet-task" ‖ requester ‖ task id), which
both sides compute; a tamperer flips it. Times are simulation seconds; no clock is read.
"""

from __future__ import annotations

import hashlib
import struct
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

DECLINE_NOTICE_S = 1.0e-3
"""Time for a provider's decline to reach the requester, s (as in the fast path)."""


def result_hash(requester: int, task: int) -> bytes:
    """The correct result's hash of task `task` of `requester`."""
    return hashlib.sha256(b"skyfleet-task" + struct.pack(">HI", requester, task)).digest()


@dataclass(frozen=True)
class Task:
    """A ground device's task, homed on `requester` (times absolute, simulation seconds)."""

    task: int
    requester: int
    data_bits: float
    cycles: float
    slot_start_s: float
    """Start of the slot the task was released in (its delay counts from here)."""
    deadline_s: float
    """Absolute deadline: slot start + T^max."""


@dataclass(frozen=True)
class Request:
    task: Task
    provider: int


@dataclass(frozen=True)
class Accept:
    task: int
    requester: int
    provider: int
    finish_s: float
    f_commit_hz: float = 0.0
    p_tx_w: float = 0.0
    """The opening of the provider's commitment (f_commit, P_tx): the requester's record of
    the offload carries it, so the contract can check it against the CommitmentTx."""


@dataclass(frozen=True)
class Decline:
    task: int
    requester: int
    provider: int
    reason: int = 1


@dataclass(frozen=True)
class Result:
    task: int
    requester: int
    provider: int
    result_hash: bytes
    t_compute_s: float = 0.0
    """Service time the provider reports (start of its run to the result), s."""


Message = Request | Accept | Decline | Result


@dataclass(frozen=True)
class Send:
    to: int
    msg: Message
    at_s: float


@dataclass(frozen=True)
class Timer:
    at_s: float
    key: tuple


@dataclass(frozen=True)
class Outcome:
    """A finished task, from its requester's side (for the metrics)."""

    task: Task
    provider: int
    """Where it was computed (the requester itself after a decline)."""
    ok: bool
    delay_s: float
    energy_j: float
    """Transmission, computation and recomputation energy of this task, J."""
    target: int = -1
    """The provider the requester chose (its decision)."""


@dataclass(frozen=True)
class Record:
    """What the requester reports to the chain about an accepted offload."""

    task: Task
    provider: int
    ok: bool
    deadline_met: bool
    hash_ok: bool
    t_compute_s: float
    f_commit_hz: float = 0.0
    p_tx_w: float = 0.0
    """The opening of the provider's commitment, as its `Accept` gave it."""


@dataclass(frozen=True)
class Commit:
    """The provider commits to serving `task` at `f_commit_hz` with `p_tx_w` (its
    CommitmentTx)."""

    task: Task
    provider: int
    f_commit_hz: float
    p_tx_w: float = 0.0


@dataclass(frozen=True)
class Spent:
    """Computation on this aircraft's CPU: the energy it spent on another's task (J; its own
    tasks' energy is in their `Outcome`) and the cycles it ran."""

    energy_j: float
    cycles: float = 0.0
    task: tuple[int, int] | None = None
    """(requester, task id) when it was another's task: its computation energy is part of
    that task's energy per task, as in the fast path."""


@dataclass(frozen=True)
class Behaviour:
    """How this aircraft serves others' tasks (the honest default changes nothing). While
    `attacking(t)` holds, each accepted task is dropped with `p_drop`, else tampered with
    `p_tamper` (one uniform draw per task, as the fast path's `provider_behaviour`), and runs
    at `cpu_fraction` of the allocated CPU."""

    p_drop: float = 0.0
    p_tamper: float = 0.0
    cpu_fraction: float = 1.0
    admission: bool = True
    attacking: Callable[[float], bool] = field(default=lambda t: True, compare=False)
    dos_per_slot: float = 0.0
    """Mean fake requests flooded per slot at the most reputable neighbour (DoS)."""


@dataclass
class _Pending:
    task: Task
    provider: int
    energy_j: float
    accepted: bool = False
    closed: bool = False
    target: int = -1
    t_bc_s: float = 0.0
    """The chain's recording latency charged to this offload (none once declined)."""
    f_commit_hz: float = 0.0
    p_tx_w: float = 0.0
    """The provider's commitment opening, from its `Accept`."""


ChainOverhead = Callable[[float, float], tuple[float, float]]
"""(P_tx W, link rate bit/s) -> (T_BC s, E_BC J) of one offloaded task at its decision."""


@dataclass
class _Job:
    task: Task
    start_s: float
    finish_s: float
    f_hz: float
    for_node: int


@dataclass
class OffloadNode:
    """One aircraft's offload state: its FIFO CPU, the tasks it waits on, the jobs it runs."""

    node: int
    cpu_max_hz: float
    kappa: float
    f_alloc_hz: float
    behaviour: Behaviour = field(default_factory=Behaviour)
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))
    """Draws the adversary's per-task choice (unused by an honest node)."""
    busy_until_s: float = 0.0
    pending: dict[int, _Pending] = field(default_factory=dict)
    jobs: dict[tuple[int, int], _Job] = field(default_factory=dict)
    p_tx_w: float = 0.0
    """The aircraft's transmit power of its current decision (its commitments carry it), W."""
    chain_overhead: ChainOverhead | None = None
    """With the chain on: what recording an offload costs, charged as the fast path does —
    T_BC added to the delay of every offload not declined (so to the deadline check), E_BC
    to the task's energy."""

    # ------------------------------------------------------------- requester side

    def submit(self, task: Task, provider: int, now_s: float, tx_s: float, p_tx_w: float) -> list:
        """Start task `task` towards `provider` (self: compute it here)."""
        if provider == self.node:
            self.pending[task.task] = _Pending(task, provider, 0.0, target=provider)
            return self._enqueue(task, now_s, self.f_alloc_hz, self.node, admission=False)
        e_tx = p_tx_w * tx_s
        t_bc = e_bc = 0.0
        if self.chain_overhead is not None:
            t_bc, e_bc = self.chain_overhead(p_tx_w, task.data_bits / max(tx_s, 1e-12))
        self.pending[task.task] = _Pending(
            task, provider, e_tx + e_bc, target=provider, t_bc_s=t_bc
        )
        return [
            Send(provider, Request(task, provider), now_s + tx_s),
            Timer(task.deadline_s, ("deadline", task.task)),
        ]

    def _on_accept(self, m: Accept, now_s: float) -> list:
        p = self.pending.get(m.task)
        if p is not None and p.provider == m.provider:
            p.accepted = True
            p.f_commit_hz, p.p_tx_w = m.f_commit_hz, m.p_tx_w
        return []

    def _on_decline(self, m: Decline, now_s: float) -> list:
        p = self.pending.get(m.task)
        if p is None or p.closed or p.provider != m.provider:
            return []
        p.provider = self.node  # computed here after all, as the fast path's fallback
        p.t_bc_s = 0.0  # nothing to record
        return self._enqueue(p.task, now_s, self.f_alloc_hz, self.node, admission=False)

    def _on_result(self, m: Result, now_s: float) -> list:
        p = self.pending.get(m.task)
        if p is None or p.closed or p.provider != m.provider:
            return []
        hash_ok = m.result_hash == result_hash(self.node, m.task)
        on_time = now_s + p.t_bc_s <= p.task.deadline_s + 1e-9
        if hash_ok and on_time:
            return self._close(p, now_s, ok=True, t_compute_s=m.t_compute_s, hash_ok=True)
        return self._fail(p, now_s, hash_ok=hash_ok)

    def _fail(self, p: _Pending, now_s: float, hash_ok: bool) -> list:
        """No (correct) result: the requester recomputes at full CPU, charged, not queued."""
        retry_s = p.task.cycles / self.cpu_max_hz
        p.energy_j += self.kappa * self.cpu_max_hz**2 * p.task.cycles
        return self._close(p, now_s + retry_s, ok=False, t_compute_s=0.0, hash_ok=hash_ok)

    def _close(self, p: _Pending, done_s: float, ok: bool, t_compute_s: float, hash_ok: bool):
        p.closed = True
        del self.pending[p.task.task]
        delay = done_s - p.task.slot_start_s + p.t_bc_s
        out: list = [Outcome(p.task, p.provider, ok, delay, p.energy_j, p.target)]
        if p.accepted and p.provider != self.node:
            deadline_met = ok or not hash_ok
            out.append(
                Record(
                    p.task, p.provider, ok, deadline_met, hash_ok, t_compute_s,
                    p.f_commit_hz, p.p_tx_w,
                )
            )  # fmt: skip
        return out

    # ------------------------------------------------------------- provider side

    def _on_request(self, m: Request, now_s: float) -> list:
        t, b = m.task, self.behaviour
        if m.provider != self.node:
            return []
        attacking = b.attacking(now_s)
        u = self.rng.random() if attacking and (b.p_drop or b.p_tamper) else 1.0
        commit = self._commit(t)
        if u < b.p_drop:
            accept = self._accept(t, t.deadline_s)
            return [commit, Send(t.requester, accept, now_s)]
        if u < b.p_drop + b.p_tamper:
            bad = bytes(x ^ 0xFF for x in result_hash(t.requester, t.task))
            return [
                commit,
                Send(t.requester, self._accept(t, now_s), now_s),
                Send(t.requester, Result(t.task, t.requester, self.node, bad), now_s),
            ]
        f = self.f_alloc_hz * (b.cpu_fraction if attacking else 1.0)
        return self._enqueue(t, now_s, f, t.requester, admission=b.admission)

    def _commit(self, t: Task) -> Commit:
        return Commit(t, self.node, self.f_alloc_hz, self.p_tx_w)

    def _accept(self, t: Task, finish_s: float) -> Accept:
        """The acceptance, with the opening of the commitment `_commit` makes."""
        return Accept(t.task, t.requester, self.node, finish_s, self.f_alloc_hz, self.p_tx_w)

    def _enqueue(self, task: Task, now_s: float, f_hz: float, for_node: int, admission: bool):
        start = max(now_s, self.busy_until_s)
        full = start + task.cycles / f_hz
        out: list = []
        if admission and full > task.deadline_s:
            return [
                Send(for_node, Decline(task.task, for_node, self.node), now_s + DECLINE_NOTICE_S)
            ]
        if start >= task.deadline_s:  # cannot start before its deadline: abandoned
            return out if for_node != self.node else self._abandon(task, now_s)
        self.busy_until_s = min(full, task.deadline_s)  # a late job is cut at its deadline
        if for_node != self.node:
            out.append(self._commit(task))
            out.append(Send(for_node, self._accept(task, full), now_s))
        if full <= task.deadline_s:
            self.jobs[(for_node, task.task)] = _Job(task, start, full, f_hz, for_node)
            out.append(Timer(full, ("done", for_node, task.task)))
        else:  # runs until its deadline and misses it; the cycles done are still spent
            ran = (task.deadline_s - start) * f_hz
            partial = self.kappa * f_hz**2 * ran
            if for_node == self.node:  # its own task: it fails at the deadline
                self.pending[task.task].energy_j += partial
                out += [Spent(0.0, ran), Timer(task.deadline_s, ("late", task.task))]
            else:
                out.append(Spent(partial, ran, (for_node, task.task)))
        return out

    def _abandon(self, task: Task, now_s: float) -> list:
        p = self.pending.get(task.task)
        return [] if p is None else self._fail(p, task.deadline_s, hash_ok=True)

    def _finish(self, for_node: int, task_id: int, now_s: float) -> list:
        job = self.jobs.pop((for_node, task_id), None)
        if job is None:
            return []
        e = self.kappa * job.f_hz**2 * job.task.cycles
        if for_node != self.node:  # the provider's energy, not the requester's
            h = result_hash(for_node, task_id)
            res = Result(task_id, for_node, self.node, h, now_s - job.start_s)
            return [Send(for_node, res, now_s), Spent(e, job.task.cycles, (for_node, task_id))]
        p = self.pending.get(task_id)
        if p is None:
            return []
        p.energy_j += e
        done = self._close(p, now_s, ok=True, t_compute_s=now_s - job.start_s, hash_ok=True)
        return [Spent(0.0, job.task.cycles), *done]

    # ------------------------------------------------------------- entry points

    def on_message(self, msg: Message, now_s: float) -> list:
        handler = _HANDLERS.get(type(msg))
        return [] if handler is None else handler(self, msg, now_s)

    def on_timer(self, key: tuple, now_s: float) -> list:
        if key[0] == "done":
            return self._finish(key[1], key[2], now_s)
        p = self.pending.get(key[1])
        if p is None or p.closed:
            return []
        if (key[0] == "deadline" and p.provider != self.node) or key[0] == "late":
            return self._fail(p, p.task.deadline_s, hash_ok=True)
        return []


_HANDLERS = {
    Request: OffloadNode._on_request,
    Accept: OffloadNode._on_accept,
    Decline: OffloadNode._on_decline,
    Result: OffloadNode._on_result,
}

__all__ = [
    "DECLINE_NOTICE_S",
    "Accept",
    "Behaviour",
    "Commit",
    "Decline",
    "OffloadNode",
    "Outcome",
    "Record",
    "Request",
    "Result",
    "Send",
    "Spent",
    "Task",
    "Timer",
    "result_hash",
]
