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
from skyfleet.trust.blocks import GENESIS_PREV, Block, check_block
from skyfleet.trust.contract import ReputationContract
from skyfleet.trust.genesis import MembershipChange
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
    """A chain in memory. By default it starts at genesis; with `base=(height, block_hash,
    contract)` it holds only the blocks above a stable checkpoint whose contract snapshot is
    `contract` (what `TrustLayer` keeps for each side of a partition: the ledger already holds
    the prefix)."""

    def __init__(
        self,
        membership: Membership,
        cfg: TrustConfig,
        n: int,
        *,
        base: tuple[int, bytes, ReputationContract] | None = None,
        weighted: bool = True,
        changes: list[MembershipChange] | None = None,
    ) -> None:
        self.membership = membership
        self.cfg = cfg
        self.n = n
        self.changes = sorted(changes or [], key=lambda c: c.height)
        """CA-signed membership changes applied as the view passes their heights."""
        self.blocks: list[Block] = []
        self.checkpoints: dict[int, tuple[bytes, bytes, ReputationContract]] = {}
        if base is None:
            self.base_height, self.base_hash = 0, GENESIS_PREV
            self._root = ReputationContract(n, cfg, weighted=weighted)
        else:
            h, bh, snap = base
            self.base_height, self.base_hash = h + 1, bh
            self._root = copy.deepcopy(snap)
            if h >= 0:
                self.checkpoints[h] = (bh, self._root.state_digest(), self._root)
        self.contract = copy.deepcopy(self._root)

    def empty_like(self) -> ChainView:
        """A view with this one's base and no blocks above it."""
        v = ChainView.__new__(ChainView)
        v.membership, v.cfg, v.n, v.changes = self.membership, self.cfg, self.n, self.changes
        v.base_height, v.base_hash, v._root = self.base_height, self.base_hash, self._root
        v.blocks = []
        v.checkpoints = {h: c for h, c in self.checkpoints.items() if h < self.base_height}
        v.contract = copy.deepcopy(self._root)
        return v

    def copy(self) -> ChainView:
        """An independent copy (checkpoint snapshots are shared; they are never mutated)."""
        v = self.empty_like()
        v.blocks = list(self.blocks)
        v.checkpoints = dict(self.checkpoints)
        v.contract = copy.deepcopy(self.contract)
        return v

    def contracts(self) -> list[ReputationContract]:
        """Every contract state this view holds (current, root, checkpoint snapshots)."""
        return [self.contract, self._root] + [c[2] for c in self.checkpoints.values()]

    @property
    def height(self) -> int:
        """Height of the next block (= number of blocks from genesis)."""
        return self.base_height + len(self.blocks)

    @property
    def head_hash(self) -> bytes:
        return self.blocks[-1].hash if self.blocks else self.base_hash

    @property
    def stable_height(self) -> int:
        return max(self.checkpoints, default=-1)

    def hash_at(self, h: int) -> bytes | None:
        if h == self.base_height - 1:
            return self.base_hash
        if self.base_height <= h < self.height:
            return self.blocks[h - self.base_height].hash
        return None

    def block_at(self, h: int) -> Block:
        return self.blocks[h - self.base_height]

    def append(self, block: Block) -> None:
        h = self.height
        if block.height != h or block.prev_hash != self.head_hash:
            raise SyncError(f"height {block.height}: does not extend head {h - 1}")
        for ch in self.changes:
            if ch.height == h:  # the membership in force at h verifies the block
                self.membership.admit(ch.record)
                self.contract.admit_new(ch.new_id, rejoin_of=ch.old_id)
        # the same per-block checks as `ledger verify`: transaction signatures, the QC
        # against a real shard size, and the order certificate of a ledger block
        why = check_block(block, self.membership, self.cfg, order=bool(block.order_sigs))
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
            self.height,
            self.head_hash,
            template.batch,
            template.view,
            template.proposer,
            template.qc,
        )
        self.append(b)
        return b

    def rollback_to_checkpoint(self, height: int) -> None:
        """Drop blocks after checkpoint `height` (-1, or the base: back to the root) and
        restore its state."""
        if height < self.base_height and height not in self.checkpoints:
            if height != self.base_height - 1:
                raise SyncError(f"checkpoint {height} is below this view's base")
            self.blocks, self.checkpoints = [], {}
            self.contract = copy.deepcopy(self._root)
            return
        bh, _, snap = self.checkpoints[height]
        self.blocks = self.blocks[: height + 1 - self.base_height]
        self.checkpoints = {h: v for h, v in self.checkpoints.items() if h <= height}
        self.contract = copy.deepcopy(snap)

    def sync_plan(self, peer: ChainView) -> tuple[int, int]:
        """(latest own checkpoint the peer confirms, -1/base if none; blocks to fetch)."""
        keep = self.base_height - 1
        for h in sorted(self.checkpoints, reverse=True):
            if peer.hash_at(h) == self.checkpoints[h][0]:
                keep = h
                break
        if keep + 1 < peer.base_height:
            raise SyncError(f"peer holds no blocks below {peer.base_height}, we need {keep + 1}")
        return keep, peer.height - (keep + 1)

    def fast_sync(self, peer: ChainView) -> SyncStats:
        """Catch up from `peer`: keep our prefix up to the latest checkpoint the peer agrees
        with, fetch (and verify) only the blocks after it."""
        keep, _ = self.sync_plan(peer)
        self.rollback_to_checkpoint(keep)
        fetched = peer.blocks[keep + 1 - peer.base_height :]
        for b in fetched:
            self.append(b)
        return SyncStats(
            len(fetched), sum(block_wire_bytes(b) for b in fetched), peer.height, keep + 1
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

    The side chains start at `base.base_height` (genesis for a plain view). `base` must hold
    a checkpoint at or before the common prefix of the sides (or be empty / its base).
    Returns the merged chain (same base as `base`) and the side order chosen by the
    reputation-weighted vote.
    """
    chains = [blocks for blocks, _ in sides]
    pre = common_prefix(chains)
    b0 = base.base_height
    cp = max((h for h in base.checkpoints if h < b0 + pre), default=b0 - 1)
    merged = base.empty_like()
    for b in chains[0][: cp + 1 - b0]:
        merged.append(b)
    rep = merged.contract.score

    def weight(i: int) -> tuple:
        nodes = sides[i][1]
        return (-float(sum(rep[j] for j in nodes if j < rep.size)), min(nodes))

    order = sorted(range(len(sides)), key=weight)
    seen: set[bytes] = set()
    for i in order:
        for b in chains[i][cp + 1 - b0 :]:
            d = b.batch.digest
            if d in seen:
                continue
            seen.add(d)
            merged.append_batch(b)
    return merged, order
