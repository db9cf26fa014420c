"""One node's SS-PBFT replica in the SIL swarm: consensus run by the agents themselves.

Every node runs the chain's own state machines (`trust.pbft.PbftInstance`, the Byzantine
wrappers of `trust.driver`, `trust.replay.ChainReplay` behind its `LedgerReplica`) over the
medium, and derives everything that decides who talks to whom from data every honest node
holds alike:

* **The shard map of round r** is `trust.plan.plan_shards` over the chain as it stood after
  the last block of round r − 2 (`LAG_ROUNDS`): the reputations of the node's own contract and
  the latest position report (`trust.tx.PositionTx`, position and speed, signed by each node
  about itself every round) of every node — the launch positions, the swarm's configuration
  as the genesis is, for a node that has none yet. Committed data only, so every honest node
  that holds those blocks derives the same shards and primaries. Pairs beyond the A2A range
  never share a shard (their frames would not arrive). A node that lacks the blocks waits and
  joins the round when it has them.
* **Transactions** a node signs (its commitments as a provider, its records as a requester,
  its position reports) go to the members of its shard as SKY_TX at the start of each round
  until they are decided; each member keeps them in its mempool, and the primary proposes,
  `PROPOSE_LAG_S` after the round starts, the mempool's transactions of its shard's signers,
  ordered by content (the fast path's `trust.rounds.proposals`).
* **A decision** (batch + commit QC) is sent by the shard's first f+1 members to every node
  outside the shard (the fast path's dissemination); any node checks its QC against the shard
  it derived.
* **The global order** is fixed by the shard maps alone: round by round, shard by shard, every
  shard of a round places exactly one block (PBFT's view change keeps a shard trying until it
  decides; nothing is skipped, so no two nodes can disagree on a height). Once a member holds
  the decisions of every earlier height it signs its block's place — (height, previous hash,
  block hash), an ORDER vote — and sends it to its shard; a quorum of ORDER votes is the
  block's order certificate. Every K-th block a quorum of the shard also signs the contract
  state after it (CHECKPOINT votes). The member appends the entry to its own ledger; the first
  f+1 members push it to every other node, and the replicas' pull sync repairs the rest.

Differences from the fast path (docs/paper-deviations.md): positions and speeds are the ones
reported on chain two rounds earlier (the fast path's layer sees the true ones), a shard that
cannot decide holds up the chain instead of failing (no omniscient "more than f Byzantine"
check), and a partitioned swarm stops placing blocks until its parts hear each other again.

The parts, as CometBFT splits its reactors: `swarm.planner.ShardPlanner` (the shard maps, first
heights and relay trees), `swarm.mempool.Mempool` (own and shard transactions),
`swarm.relay.Outbox` (framing and accounting of what is sent), `swarm.orderer.Orderer` (the
order, ORDER and CHECKPOINT votes); `ConsensusNode` runs each round's PBFT replica and is the
one sans-IO object the agent, the driver and the node program call.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from skyfleet.swarm.consensus_types import (
    LAG_ROUNDS,
    MAX_EARLY,
    CheckpointVote,
    ConsensusStats,
    Framed,
    OrderVote,
    Placed,
    Tip,
    TxOffer,
)
from skyfleet.swarm.mempool import Mempool
from skyfleet.swarm.offload import Timer
from skyfleet.swarm.orderer import Orderer, valid_decision
from skyfleet.swarm.planner import ShardPlanner
from skyfleet.swarm.relay import Outbox
from skyfleet.swarm.replica import LedgerReplica
from skyfleet.trust.blocks import GENESIS_PREV, fault_bound
from skyfleet.trust.driver import DoubleVoter, Handler
from skyfleet.trust.entry import LedgerEntry
from skyfleet.trust.genesis import Genesis
from skyfleet.trust.identity import Identity, Membership
from skyfleet.trust.pbft import Decided, PbftInstance
from skyfleet.trust.pbft import Send as PbftSend
from skyfleet.trust.pbft import Timer as PbftTimer
from skyfleet.trust.sharding import Sharding
from skyfleet.trust.tx import PositionTx, Tx

PROPOSE_LAG_S = 0.05
"""The replicas start (and the primary proposes) this long after the round starts, so that
the members' transactions of the round have reached it."""


class ConsensusNode:
    """One node's replica of the chain (see the module docstring). Sans-IO: messages and
    times in, `Send`s and `Timer`s out; timers are keyed ("pbft", r), ("propose", r) and
    ("order", height)."""

    def __init__(
        self,
        me: Identity,
        genesis: Genesis,
        replica: LedgerReplica,
        launch_pos_enu_m: np.ndarray,
        los_fn: Callable[[np.ndarray], np.ndarray],
        range_m: float,
        *,
        byzantine: bool = False,
        view_timeout_s: float = 0.25,
        rate_bps: np.ndarray | None = None,
        p_tx_w: float = 0.0,
    ) -> None:
        self.me, self.node, self.n = me, me.node_id, genesis.n_nodes
        self.cfg = genesis.trust
        self.membership = Membership(genesis.record, genesis.ca_public, genesis.chain_id)
        self.replica, self.byzantine, self.view_timeout_s = replica, byzantine, view_timeout_s
        self.stats = ConsensusStats()
        self.planner = ShardPlanner(
            self.node, self.n, self.cfg, replica.score, launch_pos_enu_m, los_fn, range_m
        )
        self.mempool = Mempool(me, self.membership)
        self.outbox = Outbox(self.node, self.stats, rate_bps, p_tx_w)
        self.orderer = Orderer(
            me,
            self.n,
            self.membership,
            self.cfg,
            replica,
            self.planner.plan,
            self.outbox,
            self.stats,
        )
        self.round_start: dict[int, float] = {}
        self.due: set[int] = set()
        """Rounds whose time has come that this node has not started (it lacks their map)."""
        self.inst: dict[int, Handler] = {}
        """Each round's PBFT replica of this node's shard."""
        self.shard_of_round: dict[int, int] = {}
        self.early: dict[int, list[Any]] = {}
        self._handlers_done: set[int] = set()
        self.t_bc_s: float | None = None
        """T_BC as this node measures it: round start → its own shard's block on its ledger
        (its transactions of the round committed), of the latest such round."""
        self.placed = Placed(-1, GENESIS_PREV, -1, 0)
        """The last block appended to this node's ledger."""
        self._seen_height = replica.height
        self._to_relay: list[LedgerEntry] = []
        self._own: list[int] = []
        """Rounds whose block of this node's own shard was appended since the last look."""
        replica.on_append = self._on_append
        self._restore()

    def _restore(self) -> None:
        """A resumed ledger's blocks (`LedgerReplica.restore`), taken as if appended now — the
        shard maps, position reports and snapshots they give — and none of them sent again."""
        if self.replica.restore() == 0:
            return
        self.orderer.tip = self.placed.next_tip()
        self._seen_height = self.replica.height
        self._to_relay, self._own = [], []
        self._prune()

    # ------------------------------------------------------------- the parts' faces

    @property
    def plans(self) -> dict[int, Sharding]:
        """The shard maps derived so far, by round."""
        return self.planner.plans

    @property
    def first(self) -> dict[int, int]:
        """Height of each round's first block (as far as the shard maps go)."""
        return self.planner.first

    @property
    def tip(self) -> Tip:
        """The next height without a decision."""
        return self.orderer.tip

    def plan(self, r: int) -> Sharding | None:
        """Round r's shards, or None while this node lacks the chain they derive from."""
        return self.planner.plan(r)

    def sign(self, tx: Tx) -> None:
        """Queue one of this node's own transactions (signed here)."""
        self.mempool.sign(tx)

    # ------------------------------------------------------------- rounds

    def start_round(
        self, r: int, now: float, pos_enu_m: np.ndarray | None = None, speed_mps: float = 0.0
    ) -> list:
        """Round r's time has come (sim time `now`); with the node's position, it also signs
        its position report of the round (`PositionTx`)."""
        self.round_start[r] = now
        if pos_enu_m is not None:
            x, y, z = (float(c) for c in pos_enu_m)
            self.sign(PositionTx(r, self.node, x, y, z, max(float(speed_mps), 0.0)))
        self.due.add(r)
        return self.outbox.count(self._start_due(now))

    def _start_due(self, now: float) -> list:
        """Start the rounds due whose shard map this node can derive now: its transactions
        to its shard, and the timer for its replica."""
        out: list = []
        for r in sorted(self.due):
            sh = self.plan(r)
            if sh is None:
                break
            self.due.discard(r)
            s = self.planner.mine[r]
            if s is None:  # in a component too small for a shard: this round waits
                for msg in self.early.pop(r, []):
                    out += self._message(msg, now)
                continue
            self.shard_of_round[r] = s
            out += self.mempool.offers(sh.shards[s], now)
            at = max(now, self.round_start[r] + PROPOSE_LAG_S)
            out.append(Timer(at, ("propose", r)))
        return out

    def _propose(self, r: int, now: float) -> list:
        """Round r's replica starts (its primary proposes); the messages it was sent early
        reach it now."""
        sh = self.plans[r]
        s = self.shard_of_round.get(r)
        if s is None or (r, s) <= self.placed.slot:
            return []  # its block is on the ledger already (this node caught up by sync)
        members = sh.shards[s]
        time_ms = int(round(self.round_start[r] * 1000))
        batch = self.mempool.proposal(r, s, members, time_ms)
        inst = PbftInstance(
            self.me, (r, s), members, self.membership, batch, view_timeout_s=self.view_timeout_s
        )
        h = (DoubleVoter if self.byzantine else Handler)(inst)
        self.inst[r] = h
        out = self._pbft(r, h.start(now), now)
        for msg in self.early.pop(r, []):
            out += self._message(msg, now)
        return out

    def _pbft(self, r: int, outs: list, now: float) -> list:
        """A replica's outputs as the swarm's, then what its decision (if any) leads to."""
        out: list = []
        for o in outs:
            if isinstance(o, PbftTimer):
                out.append(Timer(o.at, ("pbft", r)))
            elif isinstance(o, PbftSend):
                out += self.outbox.send_all(o.to, o.msg, now)
        h = self.inst[r]
        if h.decided is not None and r not in self._handlers_done:
            self._handlers_done.add(r)
            self.stats.view_changes += h.pbft.stats.view_changes
            out += self._decided(h.decided, now, own=True)
        return out

    def _decided(self, d: Decided, now: float, own: bool) -> list:
        """A decision this node holds now (its own replica's, or one it was sent): to every
        node outside the shard (if this node is one of its first f+1 members) and down the
        relay tree, then on to the order."""
        key = d.inst
        if key in self.orderer.decisions or key <= self.placed.slot:
            return []  # held already, or its block is on the ledger
        self.orderer.decisions[key] = d
        self.mempool.forget(d.batch)
        out: list = []
        r, s = key
        members = self.plans[r].shards[s]
        if own:
            self.stats.validated += len(d.batch.txs)
            if self.node in members[: fault_bound(len(members)) + 1]:
                outside = [j for j in range(self.n) if j not in members]
                out += self.outbox.send_all(outside, d, now)
        out += self.outbox.send_all(self.planner.relay_children(key), d, now)
        return out + self.orderer.advance(now)

    # ------------------------------------------------------------- messages and timers

    def on_timer(self, key: tuple, now: float) -> list:
        kind, r = key
        if kind == "propose":
            return self.outbox.count(self._propose(r, now))
        if kind == "order":
            return self.outbox.count(self.orderer.order_wait(r, now))
        h = self.inst.get(r)
        return [] if h is None else self.outbox.count(self._pbft(r, h.on_timer(key, now), now))

    def on_message(self, msg: Any, now: float) -> list:
        return self.outbox.count(self._message(msg, now))

    def _message(self, msg: Any, now: float) -> list:
        if isinstance(msg, TxOffer):
            self.mempool.on_offer(msg)
            return []
        if isinstance(msg, OrderVote | CheckpointVote):
            return self.orderer.on_vote(msg, now)
        inst = getattr(msg, "inst", None)
        if inst is None:
            return []
        r, s = inst
        sh = self.plans.get(r)
        if sh is None or self.planner.mine[r] == s:
            if r in self.inst:
                return self._pbft(r, self.inst[r].on_message(msg, now), now)
            box = self.early.setdefault(r, [])  # a round this node has not started yet
            if len(box) < MAX_EARLY and len(self.early) <= 4 * LAG_ROUNDS:
                box.append(msg)
            return []
        if isinstance(msg, Decided) and valid_decision(msg, sh, self.membership):
            return self._decided(msg, now, own=False)
        return []

    # ------------------------------------------------------------- the ledger grew

    def _on_append(self, entry: LedgerEntry) -> None:
        """The replica appended `entry` (from consensus or a peer): the new head, T_BC's and
        the relay's share of it, and the shard planner's."""
        b = entry.block.batch
        self.placed = Placed(entry.height, entry.block.hash, b.round, b.shard)
        if self.planner.mine.get(b.round) == b.shard:
            self._own.append(b.round)  # this node's own transactions of the round are in
        if b.round in self.planner.near:
            self._to_relay.append(entry)
        self.planner.on_append(entry, self.replica.score)

    def _prune(self) -> None:
        """Forget what the ledger holds now: placed heights, their decisions and the replicas
        of rounds before the last one placed (a decided replica still answers view changes
        while its round is the newest placed)."""
        last_round = self.placed.round
        self.planner.prune(self.orderer.prune(self.replica.height), last_round)
        for r in [r for r in self.inst if r < last_round]:
            self.inst.pop(r)
            self.shard_of_round.pop(r, None)

    def appended(self, now: float) -> list:
        """Call after anything that may have appended to the node's ledger: round timing,
        rounds that can start now, heights that can be signed or placed."""
        out: list = []
        while self.replica.height != self._seen_height:
            self._seen_height = self.replica.height
            for r in self._own:
                if r in self.round_start:
                    self.t_bc_s = now - self.round_start[r]
            self._own = []
            if self.placed.height + 1 > self.orderer.tip.height:
                self.orderer.tip = self.placed.next_tip()  # the ledger is ahead of the decisions
            relay, self._to_relay = self._to_relay, []
            for e in relay:  # pass blocks down the same tree as their decisions
                kids = self.planner.relay_children((e.block.batch.round, e.block.batch.shard))
                if kids:
                    out += self.replica.push(e, kids, now)
            self._prune()
            out += self._start_due(now) + self.orderer.advance(now)
        return self.outbox.count(out)


__all__ = [
    "LAG_ROUNDS",
    "PROPOSE_LAG_S",
    "CheckpointVote",
    "ConsensusNode",
    "ConsensusStats",
    "Framed",
    "OrderVote",
    "Placed",
    "Tip",
    "TxOffer",
]
