"""What becomes of each shard's decision: f+1 of its honest members disseminate it with its
QC to the other nodes of their component, and it is placed as a block — on the ledger (order
certificate, the contract executed on it, every K blocks a checkpoint) or, while the swarm is
partitioned, on its component's side chain. Records the commit and dissemination times."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from skyfleet.config import TrustConfig
from skyfleet.trust.blocks import Block, fault_bound, quorum
from skyfleet.trust.certify import Certifier, checkpoint_due, quorum_signers, vote_messages
from skyfleet.trust.contract import ReputationContract
from skyfleet.trust.ledger import Ledger
from skyfleet.trust.network import SimNetwork
from skyfleet.trust.partition import SideChains
from skyfleet.trust.pbft import Decided
from skyfleet.trust.plan import ShardPlan
from skyfleet.trust.rounds import BlockRound, DecisionLog, Done
from skyfleet.trust.sync import ChainView
from skyfleet.trust.tx import decode_tx


@dataclass
class Collected:
    """What the shards of one block interval decided and cost."""

    validated: np.ndarray
    """Per node: transactions it validated (those of its shard's committed batch)."""
    blocks: list[Block] = field(default_factory=list)
    latencies: list[float] = field(default_factory=list)
    block_comp: list[int] = field(default_factory=list)
    failed: int = 0
    """Shards whose decision was not placed (none reached, or `uncertified`)."""
    uncertified: int = 0
    """Decided, but with fewer honest members than a quorum to sign the order certificate."""
    t_done: float = 0.0


def block_of(dec: Decided, members: Sequence[int], height: int, prev_hash: bytes) -> Block:
    """The decided batch with its QC at `height` (the proposer: the deciding view's primary)."""
    proposer = members[dec.view % len(members)]
    return Block(height, prev_hash, dec.batch, dec.view, proposer, dec.qc)


def disseminate(senders: list[Done], to: list[int], net: SimNetwork, t_commit: float) -> float:
    """Each sender sends the first decision (batch + QC) to every node of `to` from its own
    decision time; returns when the last copy has arrived. (The replicas have stopped: the
    copies are accounted and timed, not delivered.)"""
    dec = senders[0][1]
    size = dec.wire_bytes()
    t_dis = t_commit
    for h, _, h_at in senders:
        t_dis = max(t_dis, net.send_many(h.node_id, to, dec, h_at, size, deliver=False))
    return t_dis


@dataclass
class Committer:
    """Places decisions on the ledger, or on the side chains while partitioned."""

    ledger: Ledger
    certifier: Certifier
    cfg: TrustConfig
    sides: SideChains
    track_stable: bool
    """Partition handling is on: ledger checkpoints become the side chains' base."""

    def collect(
        self,
        rnd: BlockRound,
        plan: ShardPlan,
        contract: ReputationContract,
        n_nodes: int,
        log: DecisionLog,
    ) -> Collected:
        """Per shard: the honest decision (all honest agree — see the safety tests), its
        dissemination by f+1 members to the other nodes of the component, and its block."""
        out = Collected(validated=np.zeros(n_nodes))
        with self.ledger.batch():  # the interval's blocks: one ledger transaction
            self._each_shard(rnd, plan, contract, log, out)
        return out

    def _each_shard(
        self,
        rnd: BlockRound,
        plan: ShardPlan,
        contract: ReputationContract,
        log: DecisionLog,
        out: Collected,
    ) -> None:
        sharded = plan.sharding.shard_of()
        for s, members in enumerate(plan.sharding.shards):
            done = rnd.decided(s, members, log)
            if not done:
                out.failed += 1
                continue
            if not self.sides.active and len(quorum_signers(members, rnd.honest)) < quorum(
                len(members)
            ):
                # more than f Byzantine members: PBFT decided with their votes, but no honest
                # quorum can certify the block's place, and a block without a valid order
                # certificate would fail `ledger verify`; its transactions stay queued
                out.failed += 1
                out.uncertified += 1
                continue
            dec = done[0][1]
            t_commit = max(h_at for _, _, h_at in done)
            out.latencies.append(t_commit)
            out.validated[list(members)] += len(dec.batch.txs)
            mine, comp = set(members), plan.comp_of[members[0]]
            to = [j for j in sharded if j not in mine and plan.comp_of[j] == comp]
            senders = done[: fault_bound(len(members)) + 1]
            out.t_done = max(out.t_done, disseminate(senders, to, rnd.net, t_commit))
            ci = plan.shard_comp[s]
            out.blocks.append(self._place(rnd, ci, dec, members, contract, t_commit))
            out.block_comp.append(ci)

    def _place(
        self,
        rnd: BlockRound,
        ci: int,
        dec: Decided,
        members: Sequence[int],
        contract: ReputationContract,
        t: float,
    ) -> Block:
        """Onto the ledger, or onto component `ci`'s side chain while partitioned."""
        if not self.sides.active:
            return self.to_ledger(dec, members, rnd.honest, contract, rnd.net, t)
        return self.to_side(self.sides.view(ci), dec, members, rnd.net, t)

    def to_ledger(
        self,
        dec: Decided,
        members: Sequence[int],
        honest: Callable[[int], bool],
        contract: ReputationContract,
        net: SimNetwork,
        t: float,
    ) -> Block:
        """Place a decided batch at the next height: the shard's honest quorum signs its order
        certificate (and, every K blocks, the checkpoint), then it goes to the ledger."""
        height = self.ledger.head_height + 1
        block = block_of(dec, members, height, self.ledger.head_hash)
        contract.execute([decode_tx(raw) for raw in dec.batch.txs], height)
        digest = contract.state_digest() if checkpoint_due(self.cfg, height) else None
        block, cp = self.certifier.certify(block, quorum_signers(members, honest), digest)
        vote_messages(members, net, t)  # ORDER
        if cp is not None:
            vote_messages(members, net, t)  # CHECKPOINT
        self.ledger.append(block, cp)
        if cp is not None and self.track_stable:
            self.sides.mark_stable(height, block.hash, contract)
        return block

    def to_side(
        self, view: ChainView, dec: Decided, members: Sequence[int], net: SimNetwork, t: float
    ) -> Block:
        """A side's committed batch goes onto its side chain (verified + executed there)."""
        block = block_of(dec, members, view.height, view.head_hash)
        view.append(block)
        if checkpoint_due(self.cfg, block.height):
            vote_messages(members, net, t)  # CHECKPOINT (the side chain made it on append)
        return block
