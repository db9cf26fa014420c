"""What the parts of a node's consensus replica (`swarm.consensus`) share: the messages they
send, the chain positions they compare, and the counters they fill."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

LAG_ROUNDS = 2
"""The shard map of round r comes from the chain as it stood after round r − LAG_ROUNDS."""
MAX_EARLY = 512
"""Messages buffered per round for a round this node has not started yet."""


@dataclass(frozen=True)
class TxOffer:
    """A signed transaction for the shard's mempool (SKY_TX)."""

    sender: int
    raw: bytes


@dataclass(frozen=True)
class OrderVote:
    """A member's signature on its block's place: `order_bytes(height, prev, block_hash)`
    (SKY_PBFT_VOTE, phase ORDER); the receiver knows height and previous hash itself."""

    inst: tuple[int, int]
    view: int
    block_hash: bytes
    sender: int
    sig: bytes


@dataclass(frozen=True)
class CheckpointVote:
    """A member's signature on the contract state after block `height` (SKY_PBFT_CHECKPOINT)."""

    height: int
    state_digest: bytes
    sender: int
    sig: bytes


@dataclass(frozen=True)
class Framed:
    """A PBFT message with a body (batch, certificate, …) sent as chunked object `object`."""

    msg: Any
    object: int


@dataclass(frozen=True)
class Tip:
    """The next height without a decision: the hash it follows and the (round, shard) whose
    block goes there (`shard` may be one past a round's last: the next round's first)."""

    height: int
    prev_hash: bytes
    round: int
    shard: int


@dataclass(frozen=True)
class Placed:
    """The last block on this node's ledger: its height, hash, round and shard."""

    height: int
    hash: bytes
    round: int
    shard: int

    @property
    def slot(self) -> tuple[int, int]:
        """(round, shard), in the order blocks are placed: an instance `inst <= slot` has
        its block on the ledger already."""
        return (self.round, self.shard)

    def next_tip(self) -> Tip:
        """The height after this block, where the shard after it places its block."""
        return Tip(self.height + 1, self.hash, self.round, self.shard + 1)


@dataclass
class ConsensusStats:
    msgs: int = 0
    bytes: int = 0
    view_changes: int = 0
    validated: int = 0
    """Transactions in the batches this node decided as a member."""
    blocks_certified: int = 0
    """Entries this node assembled from its shard's ORDER votes."""
    energy_j: float = 0.0
    """P_tx × airtime of the consensus messages sent (at the mean A2A rate to each peer)."""


__all__ = [
    "LAG_ROUNDS",
    "MAX_EARLY",
    "CheckpointVote",
    "ConsensusStats",
    "Framed",
    "OrderVote",
    "Placed",
    "Tip",
    "TxOffer",
]
