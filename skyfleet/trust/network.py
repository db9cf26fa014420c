"""A deterministic in-memory network for sans-IO replicas, with faults and accounting.

The link model is injected: `link(src, dst, now) -> Link` gives the per-pair rate, propagation
delay and outage probability (in the simulator: from `comms.channel`; in tests: any callable).
A message in outage is retransmitted after `rto_s` until delivered or `max_attempts` is spent;
every attempt is counted (messages, bytes, transmit energy P_tx·bits/rate), so T_BC and E_BC
come from what was really sent. Test faults: extra loss (not retransmitted), duplication,
reordering jitter, partitions (groups that cannot hear each other) and crashed nodes.
All randomness comes from the `np.random.Generator` passed in.
"""

from __future__ import annotations

import heapq
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Link:
    rate_bps: float
    delay_s: float = 0.0
    p_out: float = 0.0
    p_tx_w: float = 0.1


LinkModel = Callable[[int, int, float], Link]


def constant_link(
    rate_bps: float = 10e6, delay_s: float = 1e-3, p_out: float = 0.0, p_tx_w: float = 0.1
) -> LinkModel:
    link = Link(rate_bps, delay_s, p_out, p_tx_w)
    return lambda src, dst, now: link


@dataclass
class Faults:
    drop: float = 0.0
    """Probability that a delivery is silently lost (no retransmission)."""
    dup: float = 0.0
    """Probability that a delivered message is delivered twice."""
    jitter_s: float = 0.0
    """Uniform extra delay in [0, jitter_s] per delivery (reorders messages)."""
    partition: list[set[int]] | None = None
    """Groups that can only talk inside themselves; None = fully connected."""
    crashed: set[int] = field(default_factory=set)
    slow: dict[int, float] = field(default_factory=dict)
    """Extra delay added to everything a node sends, s (a slow primary)."""


@dataclass
class Accounting:
    msgs: int = 0
    """Logical messages handed to the network (one per destination)."""
    attempts: int = 0
    """Transmissions including retransmissions on outage."""
    bytes: int = 0
    delivered: int = 0
    lost: int = 0
    energy_j: dict[int, float] = field(default_factory=lambda: defaultdict(float))
    by_kind: dict[str, int] = field(default_factory=lambda: defaultdict(int))

    def snapshot(self) -> tuple[int, int, int, float]:
        return self.msgs, self.attempts, self.bytes, float(sum(self.energy_j.values()))


class SimNetwork:
    """Event queue of deliveries and timers, in sim time.

    `handlers[node](msg, now) -> outputs` and `timers[node](inst, now) -> outputs` are the
    replicas' entry points; outputs are `(dst_tuple, msg)` sends and `(at, key)` timers.
    """

    def __init__(
        self,
        link: LinkModel,
        rng: np.random.Generator,
        *,
        faults: Faults | None = None,
        rto_s: float = 0.01,
        max_attempts: int = 8,
    ) -> None:
        self.link = link
        self.rng = rng
        self.faults = faults or Faults()
        self.rto_s = rto_s
        self.max_attempts = max_attempts
        self.now = 0.0
        self.acct = Accounting()
        self._q: list = []
        self.busy_until: dict[int, float] = defaultdict(float)
        """Each node has one radio: its transmissions are serialised (unicast to each peer)."""
        self._seq = 0
        self.deliver: Callable[[int, object, float], list] = lambda n, m, t: []
        self.fire: Callable[[int, object, float], list] = lambda n, k, t: []

    def _push(self, at: float, kind: int, node: int, item: object) -> None:
        self._seq += 1
        heapq.heappush(self._q, (at, self._seq, kind, node, item))

    def can_talk(self, a: int, b: int) -> bool:
        f = self.faults
        if a in f.crashed or b in f.crashed:
            return False
        if f.partition is None:
            return True
        return any(a in g and b in g for g in f.partition)

    def send(
        self, src: int, dst: int, msg, now: float, size_bytes: int, *, deliver: bool = True
    ) -> None:
        """Transmit `msg` (accounted, radio serialised, retransmitted on outage) and queue its
        delivery; `deliver=False` accounts for it alike, with the same random draws, but
        queues nothing (messages sent once the round's replicas stopped running)."""
        self.send_many(src, (dst,), msg, now, size_bytes, deliver=deliver)

    def send_many(
        self,
        src: int,
        dsts: Sequence[int],
        msg,
        now: float,
        size_bytes: int,
        *,
        deliver: bool = True,
    ) -> float:
        """`send` to each of `dsts` in turn (one unicast each, so the same accounting, timing
        and random draws as that many `send` calls): the per-message work is done once.
        Returns the latest time a copy would arrive without jitter (end of its last attempt +
        propagation delay, delivered or not; `now` if none was sent)."""
        acct = self.acct
        faults = self.faults
        kind = type(msg).__name__
        if src in faults.crashed:
            acct.msgs += len(dsts)
            acct.by_kind[kind] += len(dsts)
            return now
        link, rng, rto, max_attempts = self.link, self.rng, self.rto_s, self.max_attempts
        busy, energy = self.busy_until, acct.energy_j
        plain = not faults.crashed and faults.partition is None
        drop, jitter, dup = faults.drop, faults.jitter_s, faults.dup
        q = self._q
        start = now + faults.slow.get(src, 0.0)
        free = busy[src]
        bits = 8 * size_bytes
        sent = attempts = lost = 0
        e_src = energy.get(src, 0.0)  # added to attempt by attempt, in the same order as before
        seq = self._seq
        latest = now
        for dst in dsts:
            sent += 1
            ln = link(src, dst, now)
            t = free if free > start else start  # max(start, free)
            airtime = bits / ln.rate_bps if ln.rate_bps > 0 else float("inf")
            p_out, e_attempt = ln.p_out, ln.p_tx_w * airtime
            for _attempt in range(max_attempts):
                attempts += 1
                e_src += e_attempt
                t += airtime
                if p_out <= 0.0 or rng.random() >= p_out:
                    break
                t += rto
            else:
                free = t
                lost += 1
                if t + ln.delay_s > latest:
                    latest = t + ln.delay_s
                continue
            free = t
            if t + ln.delay_s > latest:
                latest = t + ln.delay_s
            if not (plain or self.can_talk(src, dst)) or (drop and rng.random() < drop):
                lost += 1
                continue
            t += ln.delay_s
            if jitter:
                t += rng.random() * jitter
            if deliver:
                seq += 1
                heapq.heappush(q, (t, seq, 0, dst, msg))
            if dup and rng.random() < dup:
                t_dup = t + rng.random() * max(jitter, 1e-4)
                if deliver:
                    seq += 1
                    heapq.heappush(q, (t_dup, seq, 0, dst, msg))
        self._seq = seq
        busy[src] = free
        acct.msgs += sent
        acct.by_kind[kind] += sent
        acct.attempts += attempts
        acct.bytes += attempts * size_bytes
        acct.lost += lost
        if attempts:
            energy[src] = e_src
        return latest

    def timer(self, node: int, at: float, key: object) -> None:
        self._push(at, 1, node, key)

    def run_until(self, t_end: float, stop: Callable[[], bool] | None = None) -> None:
        q, pop, acct = self._q, heapq.heappop, self.acct
        crashed = self.faults.crashed  # the set itself: a test may crash a node mid-run
        while q and q[0][0] <= t_end:
            at, _, kind, node, item = pop(q)
            if at > self.now:
                self.now = at
            if node in crashed:
                continue
            if kind == 0:
                acct.delivered += 1
                self.deliver(node, item, self.now)
            else:
                self.fire(node, item, self.now)
            if stop is not None and stop():
                break
        else:
            self.now = max(self.now, t_end)

    def clear(self) -> None:
        self._q.clear()
