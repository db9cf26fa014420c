"""A node's orderer and certifier (`swarm.consensus`): the global order of decided batches and
the ORDER / CHECKPOINT votes that certify each block's place.

Round by round, shard by shard, every shard of a round places exactly one block, so the height
of (round r, shard s) follows from the shard maps alone. Once a member holds the decisions of
every earlier height it signs its block's place — (height, previous hash, block hash), an ORDER
vote — and sends it to its shard; a quorum of ORDER votes is the block's order certificate.
Every K-th block a quorum of the shard also signs the contract state after it (CHECKPOINT
votes). The member then seeds the entry to its own ledger and, if it is one of the shard's
first f+1, pushes it to every node that cannot certify it itself."""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field

from skyfleet.config import TrustConfig
from skyfleet.swarm.consensus_types import (
    MAX_EARLY,
    CheckpointVote,
    ConsensusStats,
    OrderVote,
    Tip,
)
from skyfleet.swarm.offload import Send, Timer
from skyfleet.swarm.relay import Outbox
from skyfleet.swarm.replica import LedgerReplica
from skyfleet.trust.blocks import (
    GENESIS_PREV,
    Block,
    Checkpoint,
    checkpoint_bytes,
    fault_bound,
    order_bytes,
    quorum,
    vote_bytes,
)
from skyfleet.trust.certify import checkpoint_due
from skyfleet.trust.commit import block_of
from skyfleet.trust.entry import LedgerEntry
from skyfleet.trust.identity import Identity, Membership
from skyfleet.trust.pbft import Decided
from skyfleet.trust.sharding import Sharding
from skyfleet.trust.tx import decode_tx

ORDER_WAIT_S = 0.25
"""A member that signed its block's place and has no order certificate this long after sends
the members that did not sign the earlier decisions it holds (and again every 4 × this)."""


@dataclass
class _Slot:
    """One height of the chain as this node sees it."""

    inst: tuple[int, int]
    members: tuple[int, ...]
    block: Block
    orders: dict[bytes, dict[int, bytes]] = field(default_factory=dict)
    cps: dict[bytes, dict[int, bytes]] = field(default_factory=dict)
    voted: bool = False
    cp_voted: bool = False
    placed: bool = False


def valid_decision(d: Decided, sh: Sharding, membership: Membership) -> bool:
    """`d`'s batch names its shard of `sh`, and its commit QC holds a quorum of that shard's
    valid signatures."""
    r, s = d.inst
    if s >= len(sh.shards):
        return False
    members = sh.shards[s]
    b = d.batch
    if (b.round, b.shard, b.shard_n) != (r, s, len(members)):
        return False
    msg = vote_bytes(b"C", r, s, d.view, b.digest)
    signers = {nid for nid, _ in d.qc}
    return len(signers) >= quorum(len(members)) and all(
        nid in members and membership.verify(nid, sig, msg) for nid, sig in d.qc
    )


class Orderer:
    """Where each decided batch goes on the chain, and this node's part in certifying it.
    `plan` is the shard planner's; `decisions` is filled by the node as it learns them."""

    def __init__(
        self,
        me: Identity,
        n: int,
        membership: Membership,
        cfg: TrustConfig,
        replica: LedgerReplica,
        plan: Callable[[int], Sharding | None],
        outbox: Outbox,
        stats: ConsensusStats,
    ) -> None:
        self.me, self.node, self.n = me, me.node_id, n
        self.membership, self.cfg, self.replica = membership, cfg, replica
        self._plan, self._outbox, self._stats = plan, outbox, stats
        self.tip = Tip(0, GENESIS_PREV, 0, 0)
        """The next height without a decision."""
        self.decisions: dict[tuple[int, int], Decided] = {}
        self.slots: dict[int, _Slot] = {}
        self.by_inst: dict[tuple[int, int], int] = {}
        self.pending_votes: dict[tuple[int, int], list[OrderVote]] = {}
        """ORDER votes for instances this node has not placed a slot for yet."""
        self.pending_cps: dict[int, list[CheckpointVote]] = {}
        """CHECKPOINT votes for heights this node has no slot for yet (its decision of the
        height came after a peer's vote: dropped, the checkpoint could miss its quorum)."""

    def advance(self, now: float) -> list:
        """Extend the chain of known decisions; sign ORDER / CHECKPOINT where this node is a
        member; place what is certified."""
        height, prev, r, s = self.tip.height, self.tip.prev_hash, self.tip.round, self.tip.shard
        while True:
            sh = self._plan(r)
            if sh is None:
                break
            if s >= len(sh.shards):
                r, s = r + 1, 0
                continue
            d = self.decisions.get((r, s))
            if d is None:
                break
            members = sh.shards[s]
            block = block_of(d, members, height, prev)
            self.slots[height] = slot = _Slot((r, s), members, block)
            self.by_inst[(r, s)] = height
            for v in self.pending_cps.pop(height, []):
                self._record_checkpoint(slot, v)
            height, prev, s = height + 1, block.hash, s + 1
        self.tip = Tip(height, prev, r, s)
        out: list = []
        for h in sorted(self.slots):
            out += self._work(h, now)
        return out

    def _work(self, h: int, now: float) -> list:
        """Height h's next step here: this node's ORDER vote, then (with a quorum of them)
        its CHECKPOINT vote where one is due, then (with a quorum of those) the entry."""
        slot = self.slots[h]
        if self.node not in slot.members or slot.placed:
            return []
        peers = [m for m in slot.members if m != self.node]
        out = [] if slot.voted else self._vote_order(h, slot, peers, now)
        q = quorum(len(slot.members))
        sigs = slot.orders.get(slot.block.hash, {})
        if len(sigs) < q:
            return out
        cp = None
        if checkpoint_due(self.cfg, h):
            if self.replica.height != h:
                return out  # the state digest needs every earlier block applied here
            cp, sent = self._checkpoint(h, slot, peers, q, now)
            out += sent
            if cp is None:
                return out
        return out + self._place(slot, sigs, q, cp, now)

    def _vote_order(self, h: int, slot: _Slot, peers: list[int], now: float) -> list:
        slot.voted = True
        sig = self.me.sign(slot.block.order_bytes())
        slot.orders.setdefault(slot.block.hash, {})[self.node] = sig
        vote = OrderVote(slot.inst, slot.block.view, slot.block.hash, self.node, sig)
        out: list = [Send(m, vote, now) for m in peers]
        out.append(Timer(now + ORDER_WAIT_S, ("order", h)))
        for v in self.pending_votes.pop(slot.inst, []):
            self._record_vote(v)
        return out

    def _checkpoint(
        self, h: int, slot: _Slot, peers: list[int], q: int, now: float
    ) -> tuple[Checkpoint | None, list]:
        """This node's CHECKPOINT vote on the state after height h (sent once), and the
        checkpoint once a quorum of the shard signed the same state."""
        digest = self._state_after(slot.block)
        out: list = []
        if not slot.cp_voted:
            slot.cp_voted = True
            sig = self.me.sign(checkpoint_bytes(h, slot.block.hash, digest))
            slot.cps.setdefault(digest, {})[self.node] = sig
            out += [Send(m, CheckpointVote(h, digest, self.node, sig), now) for m in peers]
        cps = slot.cps.get(digest, {})
        if len(cps) < q:
            return None, out
        return Checkpoint(h, slot.block.hash, digest, tuple(sorted(cps.items()))[:q]), out

    def _place(
        self, slot: _Slot, sigs: dict[int, bytes], q: int, cp: Checkpoint | None, now: float
    ) -> list:
        """The certified entry to this node's ledger; the shard's first f+1 members push it."""
        block = dataclasses.replace(slot.block, order_sigs=tuple(sorted(sigs.items()))[:q])
        entry = LedgerEntry(block, cp)
        slot.placed = True
        self._stats.blocks_certified += 1
        self.replica.seed(entry)
        if self.node not in slot.members[: fault_bound(len(slot.members)) + 1]:
            return []
        # every node outside the shard, and the members whose ORDER vote never came (they
        # lack an earlier decision, so they cannot certify the block themselves)
        others = [j for j in range(self.n) if j not in slot.members or j not in sigs]
        return self.replica.push(entry, others, now)

    def order_wait(self, h: int, now: float) -> list:
        """Height h is not placed here yet: the members whose ORDER vote is missing probably
        lack a decision of an earlier height (its senders may be out of their range), so this
        node sends them every decision it holds below h; and since a vote is sent once and a
        frame can be lost, it sends its own ORDER and CHECKPOINT votes again to the members
        whose votes it lacks (they are likely to lack its own). Then it looks again later."""
        slot = self.slots.get(h)
        if slot is None or slot.placed:
            return []
        sigs = slot.orders.get(slot.block.hash, {})
        missing = [m for m in slot.members if m not in sigs and m != self.node]
        out: list = []
        for x in sorted(self.slots):
            if x >= h:
                break
            d = self.decisions.get(self.slots[x].inst)
            if d is not None:
                out += self._outbox.send_all(missing, d, now)
        out += self._votes_again(h, slot, missing, now)
        return out + [Timer(now + 4 * ORDER_WAIT_S, ("order", h))]

    def _votes_again(self, h: int, slot: _Slot, missing: list[int], now: float) -> list:
        """This node's ORDER vote on height h to `missing`, and its CHECKPOINT vote to the
        members whose CHECKPOINT on the same state it has not received."""
        out: list = []
        mine = slot.orders.get(slot.block.hash, {}).get(self.node)
        if mine is not None:
            vote = OrderVote(slot.inst, slot.block.view, slot.block.hash, self.node, mine)
            out += [Send(m, vote, now) for m in missing]
        for digest, cps in slot.cps.items():
            sig = cps.get(self.node)
            if sig is not None:
                cp = CheckpointVote(h, digest, self.node, sig)
                out += [Send(m, cp, now) for m in slot.members if m not in cps]
        return out

    def _state_after(self, block: Block) -> bytes:
        contract = copy.deepcopy(self.replica.replay.contract)
        contract.execute([decode_tx(t) for t in block.batch.txs], block.height)
        return contract.state_digest()

    def on_vote(self, v: OrderVote | CheckpointVote, now: float) -> list:
        if isinstance(v, CheckpointVote):
            slot = self.slots.get(v.height)
            if slot is None:
                if v.height >= self.replica.height:  # its slot may come: keep it until then
                    box = self.pending_cps.setdefault(v.height, [])
                    if len(box) < 2 * MAX_EARLY and len(self.pending_cps) <= 64:
                        box.append(v)
                return []
            self._record_checkpoint(slot, v)
            return self._work(v.height, now)
        h = self.by_inst.get(v.inst)
        if h is None:
            box = self.pending_votes.setdefault(v.inst, [])
            if len(box) < 2 * MAX_EARLY and len(self.pending_votes) <= 64:
                box.append(v)
            return []
        self._record_vote(v)
        return self._work(h, now) if h in self.slots else []

    def _record_checkpoint(self, slot: _Slot, v: CheckpointVote) -> None:
        if v.sender in slot.members and self.membership.verify(
            v.sender, v.sig, checkpoint_bytes(v.height, slot.block.hash, v.state_digest)
        ):
            slot.cps.setdefault(v.state_digest, {})[v.sender] = v.sig

    def _record_vote(self, v: OrderVote) -> None:
        h = self.by_inst[v.inst]
        slot = self.slots.get(h)
        if slot is None or v.sender not in slot.members:
            return  # placed here already, or not a member's
        prev = slot.block.prev_hash
        if self.membership.verify(v.sender, v.sig, order_bytes(h, prev, v.block_hash)):
            slot.orders.setdefault(v.block_hash, {})[v.sender] = v.sig

    def prune(self, height: int) -> list[tuple[int, int]]:
        """Forget the heights below `height` (the ledger holds them) with their decisions and
        votes; returns the instances forgotten."""
        for h in [x for x in self.slots if x < height]:
            self.slots.pop(h)
        gone = [k for k, h in self.by_inst.items() if h < height]
        for key in gone:
            self.by_inst.pop(key)
            self.decisions.pop(key, None)
            self.pending_votes.pop(key, None)
        for h in [x for x in self.pending_cps if x < height]:
            self.pending_cps.pop(h)
        return gone


__all__ = ["ORDER_WAIT_S", "Orderer", "valid_decision"]
