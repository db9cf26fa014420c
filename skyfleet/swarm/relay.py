"""How a node's consensus replica (`swarm.consensus`) sends: PBFT bodies framed as numbered
chunked objects, every consensus message counted (messages, bytes, airtime energy), and the
broadcast tree that carries a shard's decision and block beyond the radio range of its
senders."""

from __future__ import annotations

from typing import Any

import numpy as np

from skyfleet.swarm.consensus_types import (
    CheckpointVote,
    ConsensusStats,
    Framed,
    OrderVote,
    TxOffer,
)
from skyfleet.swarm.offload import Send
from skyfleet.trust.blocks import fault_bound
from skyfleet.trust.certify import CertVote

OBJECT_BASE = 1 << 31
"""Consensus objects' ids start here (block sync's count from 1)."""


def relay_tree(near: np.ndarray, members: tuple[int, ...], node: int) -> list[int]:
    """The nodes `node` passes a shard's decision and block on to: a broadcast tree over the
    radio-range graph `near` (committed data, so every node draws the same tree), rooted at
    the shard's f+1 senders among `members` — a node that hears no sender gets it from the
    lowest-id node of the layer before it that it hears."""
    n = len(near)
    src = list(members[: fault_bound(len(members)) + 1])
    seen = set(members)
    layer = [j for j in range(n) if j not in seen and near[src, j].any()]
    seen |= set(layer)
    mine: list[int] = []
    while layer:
        nxt = []
        for k in range(n):
            if k in seen:
                continue
            heard = [p for p in layer if near[p, k]]
            if heard:
                nxt.append(k)
                if min(heard) == node:
                    mine.append(k)
        seen |= set(nxt)
        layer = nxt
    return mine


class Outbox:
    """Node `node`'s consensus sends: `send_all` frames a message with a body as a chunked
    object of its own, `count` adds what was sent to `stats` (block sync's messages are the
    replica's, not counted here)."""

    def __init__(
        self,
        node: int,
        stats: ConsensusStats,
        rate_bps: np.ndarray | None = None,
        p_tx_w: float = 0.0,
    ) -> None:
        self.node, self.stats = node, stats
        self._rate, self._p_tx_w = rate_bps, p_tx_w
        self._objects = OBJECT_BASE

    def send_all(self, to, msg: Any, now: float) -> list:
        if getattr(msg, "batch", None) is not None or getattr(msg, "cert", None) is not None:
            self._objects += 1
            msg = Framed(msg, self._objects)
        return [Send(n, msg, now) for n in to if n != self.node]

    def count(self, out: list) -> list:
        """Account the consensus messages among `out`; returns `out`."""
        st = self.stats
        for o in out:
            if not isinstance(o, Send):
                continue
            size = _wire_bytes(o.msg.msg if isinstance(o.msg, Framed) else o.msg)
            if size is None:
                continue
            st.msgs += 1
            st.bytes += size
            if self._rate is not None:
                st.energy_j += self._p_tx_w * 8.0 * size / max(self._rate[o.to], 1.0)
        return out


def _wire_bytes(m: Any) -> int | None:
    """A consensus message's size on the wire (None: not a consensus message)."""
    if isinstance(m, TxOffer):
        return 4 + len(m.raw)
    if isinstance(m, OrderVote | CheckpointVote):
        return CertVote.wire_bytes()
    if hasattr(m, "inst"):
        return m.wire_bytes()
    return None


__all__ = ["OBJECT_BASE", "Outbox", "relay_tree"]
