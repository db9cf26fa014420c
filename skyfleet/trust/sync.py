"""Checkpoint-based fast sync and partition merge (paper Sec. III-E, optimization 2).

`ChainView` is a node's chain in memory: blocks verified on append (hash link + commit QC),
the contract executed on each, a checkpoint (block hash, state digest, contract snapshot)
every K blocks. A reconnected node calls `fast_sync(peer)`: it keeps everything up to its
latest checkpoint that the peer's chain confirms and fetches only the blocks after it.

Partitions: each side keeps committing on its own. `merge_partitions` rebuilds one chain from
the common prefix: the sides are ranked by a reputation-weighted vote (the summed on-chain
reputation of each side's nodes, at the common checkpoint), the winner's suffix goes first
and every other side's batches not already present follow in their own order. A commit QC
signs the batch digest, not the height, so re-linked batches keep valid certificates and no
batch an honest quorum committed is dropped; the contract is re-executed on the merged order.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

from skyfleet.config import TrustConfig
from skyfleet.trust.blocks import GENESIS_PREV, Block, check_qc
from skyfleet.trust.contract import ReputationContract
from skyfleet.trust.identity import Membership
from skyfleet.trust.tx import decode_tx


class SyncError(ValueError):
    """A block that fails verification during sync or merge."""


def block_wire_bytes(b: Block) -> int:
    return len(b.header()) + sum(len(t) for t in b.batch.txs) + 66 * len(b.qc)


@dataclass(frozen=True)
class SyncStats:
    fetched_blocks: int
    fetched_bytes: int
    full_blocks: int
    """Blocks a full resync would have fetched."""
    from_height: int


class ChainView:
    def __init__(self, membership: Membership, cfg: TrustConfig, n: int) -> None:
        self.membership = membership
        self.cfg = cfg
        self.n = n
        self.blocks: list[Block] = []
        self.contract = ReputationContract(n, cfg)
        self.checkpoints: dict[int, tuple[bytes, bytes, ReputationContract]] = {}

    @property
    def head_hash(self) -> bytes:
        return self.blocks[-1].hash if self.blocks else GENESIS_PREV

    @property
    def stable_height(self) -> int:
        return max(self.checkpoints, default=-1)

    def append(self, block: Block) -> None:
        h = len(self.blocks)
        if block.height != h or block.prev_hash != self.head_hash:
            raise SyncError(f"height {block.height}: does not extend head {h - 1}")
        why = check_qc(block, self.membership)
        if why:
            raise SyncError(f"height {h}: {why}")
        self.contract.execute([decode_tx(t) for t in block.batch.txs], h)
        self.blocks.append(block)
        k = self.cfg.checkpoint_blocks
        if h % k == k - 1:
            self.checkpoints[h] = (
                block.hash,
                self.contract.state_digest(),
                copy.deepcopy(self.contract),
            )

    def append_batch(self, template: Block) -> Block:
        """Re-link `template`'s batch + QC at this chain's next height."""
        b = Block(
            len(self.blocks),
            self.head_hash,
            template.batch,
            template.view,
            template.proposer,
            template.qc,
        )
        self.append(b)
        return b

    def rollback_to_checkpoint(self, height: int) -> None:
        """Drop blocks after checkpoint `height` (-1: back to genesis) and restore its state."""
        if height < 0:
            self.blocks, self.checkpoints = [], {}
            self.contract = ReputationContract(self.n, self.cfg)
            return
        bh, _, snap = self.checkpoints[height]
        self.blocks = self.blocks[: height + 1]
        self.checkpoints = {h: v for h, v in self.checkpoints.items() if h <= height}
        self.contract = copy.deepcopy(snap)

    def fast_sync(self, peer: ChainView) -> SyncStats:
        """Catch up from `peer`: keep our prefix up to the latest checkpoint the peer agrees
        with, fetch (and verify) only the blocks after it."""
        keep = -1
        for h in sorted(self.checkpoints, reverse=True):
            if h < len(peer.blocks) and peer.blocks[h].hash == self.checkpoints[h][0]:
                keep = h
                break
        self.rollback_to_checkpoint(keep)
        fetched = peer.blocks[keep + 1 :]
        for b in fetched:
            self.append(b)
        return SyncStats(
            len(fetched), sum(block_wire_bytes(b) for b in fetched), len(peer.blocks), keep + 1
        )


def common_prefix(chains: list[list[Block]]) -> int:
    """Number of leading blocks all chains share."""
    n = min(len(c) for c in chains)
    for i in range(n):
        if len({c[i].hash for c in chains}) != 1:
            return i
    return n


def merge_partitions(
    base: ChainView, sides: list[tuple[list[Block], list[int]]]
) -> tuple[ChainView, list[int]]:
    """Merge the chains of partition sides; `sides` = (blocks, the side's node ids).

    `base` must hold a checkpoint at or before the common prefix of the sides (or be empty).
    Returns the merged chain and the side order chosen by the reputation-weighted vote.
    """
    chains = [blocks for blocks, _ in sides]
    pre = common_prefix(chains)
    cp = max((h for h in base.checkpoints if h < pre), default=-1)
    merged = ChainView(base.membership, base.cfg, base.n)
    for b in chains[0][: cp + 1]:
        merged.append(b)
    rep = merged.contract.score

    def weight(i: int) -> tuple:
        nodes = sides[i][1]
        return (-float(sum(rep[j] for j in nodes if j < rep.size)), min(nodes))

    order = sorted(range(len(sides)), key=weight)
    seen: set[bytes] = set()
    for i in order:
        for b in chains[i][cp + 1 :]:
            d = b.batch.digest
            if d in seen:
                continue
            seen.add(d)
            merged.append_batch(b)
    return merged, order
