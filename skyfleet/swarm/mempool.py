"""A node's mempool (`swarm.consensus`): the transactions it signs itself, which it offers its
shard at every round start until they are decided, and the transactions its shard's members
offered it, from which its shard's primary proposes."""

from __future__ import annotations

from skyfleet.swarm.consensus_types import TxOffer
from skyfleet.swarm.offload import Send
from skyfleet.trust.blocks import Batch
from skyfleet.trust.identity import Identity, Membership
from skyfleet.trust.tx import Tx, TxError, decode_tx, tx_hash, verify_tx

MAX_MEMPOOL = 4096


class Mempool:
    def __init__(self, me: Identity, membership: Membership) -> None:
        self.me, self.node = me, me.node_id
        self.membership = membership
        self.own: dict[bytes, Tx] = {}
        """This node's own signed transactions not yet decided."""
        self.pool: dict[bytes, Tx] = {}
        """Every transaction held for a proposal (its own and its shard's members'), by hash."""

    def sign(self, tx: Tx) -> None:
        """Queue one of this node's own transactions (signed here)."""
        signed = tx.signed(self.me)
        self.own[tx_hash(signed)] = signed
        self.pool.setdefault(tx_hash(signed), signed)

    def on_offer(self, m: TxOffer) -> None:
        """A member's transaction (SKY_TX): kept if its signature holds and there is room."""
        if len(self.pool) >= MAX_MEMPOOL:
            return
        try:
            tx = decode_tx(m.raw)
        except TxError:
            return
        if verify_tx(tx, self.membership):
            self.pool.setdefault(tx_hash(tx), tx)

    def forget(self, batch: Batch) -> None:
        """`batch` is decided: its transactions are no longer offered or proposed."""
        for raw in batch.txs:
            h = tx_hash(decode_tx(raw))
            self.own.pop(h, None)
            self.pool.pop(h, None)

    def offers(self, members: tuple[int, ...], now: float) -> list[Send]:
        """The round start's SKY_TX: every own undecided transaction to every other member."""
        out: list[Send] = []
        for m in members:
            if m != self.node:
                out += [Send(m, TxOffer(self.node, tx.to_bytes()), now) for tx in self.own.values()]
        return out

    def proposal(self, r: int, s: int, members: tuple[int, ...], time_ms: int) -> Batch:
        """Shard s of round r's batch: the pool's transactions of the shard's signers, ordered
        by content (the fast path's `trust.rounds.proposals`)."""
        mine = set(members)
        txs = sorted((t for t in self.pool.values() if t.signer in mine), key=lambda t: t.encode())
        return Batch(r, s, len(members), time_ms, tuple(t.to_bytes() for t in txs))


__all__ = ["MAX_MEMPOOL", "Mempool"]
