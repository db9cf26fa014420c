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
from collections.abc import Callable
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
        acct = self.acct
        acct.msgs += 1
        acct.by_kind[type(msg).__name__] += 1
        faults = self.faults
        if src in faults.crashed:
            return
        ln = self.link(src, dst, now)
        busy = self.busy_until
        t, free = now + faults.slow.get(src, 0.0), busy[src]
        if free > t:  # max(t, free)
            t = free
        bits = 8 * size_bytes
        airtime = bits / ln.rate_bps if ln.rate_bps > 0 else float("inf")
        p_out, e_attempt, energy = ln.p_out, ln.p_tx_w * airtime, acct.energy_j
        rng = self.rng
        for _attempt in range(self.max_attempts):
            acct.attempts += 1
            acct.bytes += size_bytes
            energy[src] += e_attempt
            t += airtime
            if p_out <= 0.0 or rng.random() >= p_out:
                break
            t += self.rto_s
        else:
            busy[src] = t
            acct.lost += 1
            return
        busy[src] = t
        talk = (not faults.crashed and faults.partition is None) or self.can_talk(src, dst)
        if not talk or (faults.drop and rng.random() < faults.drop):
            acct.lost += 1
            return
        t += ln.delay_s
        if faults.jitter_s:
            t += rng.random() * faults.jitter_s
        if deliver:
            self._push(t, 0, dst, msg)
        if faults.dup and rng.random() < faults.dup:
            t_dup = t + rng.random() * max(faults.jitter_s, 1e-4)
            if deliver:
                self._push(t_dup, 0, dst, msg)

    def timer(self, node: int, at: float, key: object) -> None:
        self._push(at, 1, node, key)

    def run_until(self, t_end: float, stop: Callable[[], bool] | None = None) -> None:
        while self._q and self._q[0][0] <= t_end:
            at, _, kind, node, item = heapq.heappop(self._q)
            self.now = max(self.now, at)
            if node in self.faults.crashed:
                continue
            if kind == 0:
                self.acct.delivered += 1
                self.deliver(node, item, self.now)
            else:
                self.fire(node, item, self.now)
            if stop is not None and stop():
                break
        else:
            self.now = max(self.now, t_end)

    def clear(self) -> None:
        self._q.clear()
