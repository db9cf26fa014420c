"""Replaying a chain block by block with every check `ledger verify` makes: the one set of
rules for an offline verify of a ledger file and for a replica that takes blocks from peers.

`ChainReplay(genesis)` starts at genesis (its membership, an empty contract). `check(block,
stored_hash, checkpoint)` accepts the next block only if it extends the head (height, previous
hash), its hash matches, it passes `check_block` (shard size, commit QC, order certificate,
every transaction's signature), it repeats neither a (round, shard) nor a batch, and — every
K blocks — it comes with a checkpoint of its hash and of the contract state after it, signed
by a quorum of its shard. An accepted block is executed by the contract; a refused one
changes nothing (the contract is restored if the checkpoint's digest was what failed).
CA-signed membership changes are admitted as the replay reaches their heights.
"""

from __future__ import annotations

import copy
from collections.abc import Iterable

from skyfleet.trust.blocks import GENESIS_PREV, Block, Checkpoint, check_block, check_quorum
from skyfleet.trust.contract import ReputationContract
from skyfleet.trust.genesis import Genesis, MembershipChange
from skyfleet.trust.identity import Membership
from skyfleet.trust.tx import decode_tx


class ChainReplay:
    """The state of a chain replayed from genesis (see the module docstring)."""

    def __init__(self, genesis: Genesis) -> None:
        g = genesis
        self.genesis = g
        self.cfg = g.trust
        self.membership = Membership(g.record, g.ca_public, g.chain_id)
        self.contract = ReputationContract(g.n_nodes, self.cfg, weighted=g.weighted_feedback)
        self.height = 0
        """Height of the next block (blocks replayed so far)."""
        self.head_hash = GENESIS_PREV
        self.confirmed = -1
        """Highest height a quorum-signed checkpoint covers."""
        self._changes: list[MembershipChange] = []
        self._known: set[bytes] = set()
        """Encodings of the changes queued or applied (a change offered twice counts once)."""
        self._slots: set[tuple[int, int]] = set()
        self._digests: set[bytes] = set()

    def add_changes(self, changes: Iterable[MembershipChange]) -> tuple[int | None, str]:
        """Queue CA-signed membership changes (in height order, none below the head); returns
        (height, reason) of the first bad one, or (None, "")."""
        g = self.genesis
        last = self._changes[-1].height if self._changes else self.height
        for ch in changes:
            if ch.encode() in self._known:
                continue
            if not ch.check(g.ca_public, g.chain_id):
                return ch.height, "membership change not signed by the CA"
            if ch.height < last:
                return None, "membership changes out of order"
            self._changes.append(ch)
            self._known.add(ch.encode())
            last = ch.height
        return None, ""

    def check(self, block: Block, stored_hash: bytes, checkpoint: Checkpoint | None) -> str | None:
        """Accept `block` as the next one (None) or say why not; see the module docstring."""
        height = self.height
        while self._changes and self._changes[0].height <= height:
            ch = self._changes.pop(0)
            self.membership.admit(ch.record)  # a revoked key verifies only before its revocation
            self.contract.admit_new(ch.new_id, rejoin_of=ch.old_id)
        if block.height != height:
            return f"header says height {block.height}"
        if block.prev_hash != self.head_hash:
            return "prev_hash does not match the previous block's hash"
        if block.hash != stored_hash:
            return "block hash does not match its header"
        why = check_block(block, self.membership, self.cfg)
        if why:
            return why
        b = block.batch
        if (b.round, b.shard) in self._slots:
            return f"a second block for (round, shard) = ({b.round}, {b.shard})"
        if b.digest in self._digests:
            return "batch already in the chain"
        k = self.cfg.checkpoint_blocks
        due = height % k == k - 1
        if due:
            why = self._check_checkpoint(block, checkpoint)
            if why:
                return why
        elif checkpoint is not None:
            return "checkpoint where none is due"
        else:
            self._execute(block)
        self._slots.add((b.round, b.shard))
        self._digests.add(b.digest)
        self.height, self.head_hash = height + 1, block.hash
        if due:
            self.confirmed = height
        return None

    def _check_checkpoint(self, block: Block, cp: Checkpoint | None) -> str | None:
        """Execute `block` and check its checkpoint; restore the contract if that fails."""
        if cp is None:
            return "checkpoint missing"
        if cp.block_hash != block.hash:
            return "checkpoint block hash does not match the block"
        before = copy.deepcopy(self.contract)
        self._execute(block)
        why = None
        if cp.state_digest != self.contract.state_digest():
            why = "checkpoint state digest does not match the replayed contract"
        elif not cp.sigs:
            why = "checkpoint is unsigned"
        else:  # a quorum of the checkpointed block's shard vouches for the state, as its QC
            why = check_quorum(
                cp.sigs, cp.sign_bytes(), block.batch.shard_n, self.membership, "checkpoint"
            )
        if why:
            self.contract = before
        return why

    def _execute(self, block: Block) -> None:
        self.contract.execute([decode_tx(t) for t in block.batch.txs], block.height)


__all__ = ["ChainReplay"]
