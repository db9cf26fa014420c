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
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from skyfleet.config import TrustConfig
from skyfleet.swarm.offload import Send, Timer
from skyfleet.swarm.replica import LedgerReplica
from skyfleet.trust.blocks import (
    GENESIS_PREV,
    Batch,
    Block,
    Checkpoint,
    checkpoint_bytes,
    fault_bound,
    order_bytes,
    quorum,
    vote_bytes,
)
from skyfleet.trust.certify import CertVote, checkpoint_due
from skyfleet.trust.commit import block_of
from skyfleet.trust.driver import DoubleVoter, Handler
from skyfleet.trust.entry import LedgerEntry
from skyfleet.trust.genesis import Genesis
from skyfleet.trust.identity import Identity, Membership
from skyfleet.trust.pbft import Decided, PbftInstance
from skyfleet.trust.pbft import Send as PbftSend
from skyfleet.trust.pbft import Timer as PbftTimer
from skyfleet.trust.plan import plan_shards, shard_nodes
from skyfleet.trust.sharding import Sharding, components
from skyfleet.trust.tx import PositionTx, Tx, TxError, decode_tx, tx_hash, verify_tx

LAG_ROUNDS = 2
"""The shard map of round r comes from the chain as it stood after round r − LAG_ROUNDS."""
PROPOSE_LAG_S = 0.05
"""The replicas start (and the primary proposes) this long after the round starts, so that
the members' transactions of the round have reached it."""
ORDER_WAIT_S = 0.25
"""A member that signed its block's place and has no order certificate this long after sends
the members that did not sign the earlier decisions it holds (and again every 4 × this)."""
OBJECT_BASE = 1 << 31
"""Consensus objects' ids start here (block sync's count from 1)."""
MAX_MEMPOOL = 4096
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


def _within_range(sh: Sharding, near: np.ndarray, min_size: int) -> Sharding:
    """Every shard with its members all in radio range of each other: the member out of range
    of the most others leaves (lowest id first on ties) until none is; a shard left smaller
    than 3f+1 waits this round. (The shard rule folds stragglers into the best cluster even
    against P_th, which can put a pair beyond range together.)"""
    out = []
    for members in sh.shards:
        keep = list(members)
        while True:
            far = [int((~near[m, keep]).sum()) for m in keep]
            if max(far) == 0:
                break
            keep.pop(far.index(max(far)))
        if len(keep) >= min_size:
            out.append(tuple(keep))
    return Sharding(tuple(out), sh.relaxed)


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
        self.me, self.node = me, me.node_id
        g = genesis
        self.cfg: TrustConfig = g.trust
        self.n = g.n_nodes
        self.membership = Membership(g.record, g.ca_public, g.chain_id)
        self.replica = replica
        self.byzantine = byzantine
        self.view_timeout_s = view_timeout_s
        self._rate = rate_bps
        self._p_tx_w = p_tx_w
        self._los_fn, self._range_m = los_fn, range_m
        launch = (np.asarray(launch_pos_enu_m, float), np.zeros(self.n))
        r0 = np.array(replica.score, copy=True)
        self.snap: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {
            -r: (r0, *launch) for r in range(1, LAG_ROUNDS + 1)
        }
        """(reputations, positions, speeds) after the last block of each round (rounds
        before 0: the genesis' reputations and the launch positions)."""
        self._reported = (launch[0].copy(), launch[1].copy(), np.full(self.n, -1))
        """The latest committed position report of every node: position, speed, round."""
        self.plans: dict[int, Sharding] = {}
        self._near: dict[int, np.ndarray] = {}
        """Which nodes are in radio range of which, at the positions each round's map used."""
        self._relays: dict[tuple[int, int], list[int]] = {}
        self._to_relay: list[LedgerEntry] = []
        self.mine: dict[int, int | None] = {}
        """This node's shard in each round planned (None: it waits that round)."""
        self.first: dict[int, int] = {0: 0}
        """Height of each round's first block."""
        self.round_start: dict[int, float] = {}
        self.due: set[int] = set()
        self.inst: dict[int, Handler] = {}
        self.shard_of_round: dict[int, int] = {}
        self.early: dict[int, list[Any]] = {}
        self.decisions: dict[tuple[int, int], Decided] = {}
        self.slots: dict[int, _Slot] = {}
        self.by_inst: dict[tuple[int, int], int] = {}
        self.pending_votes: dict[tuple[int, int], list[Any]] = {}
        self.tip = (0, GENESIS_PREV, 0, 0)
        """(height, previous hash, round, shard) of the next height without a decision."""
        self.pool: dict[bytes, Tx] = {}
        """This node's own signed transactions not yet decided."""
        self.mempool: dict[bytes, Tx] = {}
        self.stats = ConsensusStats()
        self.t_bc_s: float | None = None
        """T_BC as this node measures it: round start → its own shard's block on its ledger
        (its transactions of the round committed), of the latest such round."""
        self._objects = OBJECT_BASE
        self._seen_height = replica.height
        self._handlers_done: set[int] = set()
        self._last = (-1, GENESIS_PREV, -1, 0)
        """(height, hash, round, shard) of the last block appended."""
        self._own: list[int] = []
        """Rounds whose block of this node's own shard was appended since the last look."""
        replica.on_append = self._on_append
        self._restore()

    def _restore(self) -> None:
        """A resumed ledger's blocks (`LedgerReplica.restore`), taken as if appended now — the
        shard maps, position reports and snapshots they give — and none of them sent again."""
        if self.replica.restore() == 0:
            return
        height, head, r, s = self._last
        self.tip = (height + 1, head, r, s + 1)
        self._seen_height = self.replica.height
        self._to_relay, self._own = [], []
        self._prune()

    # ------------------------------------------------------------- the shard map

    def plan(self, r: int) -> Sharding | None:
        """Round r's shards, or None while this node lacks the chain they derive from."""
        sh = self.plans.get(r)
        if sh is not None:
            return sh
        got = self.snap.get(r - LAG_ROUNDS)
        if got is None:
            return None
        rep, pos, speed = got
        cfg = self.cfg
        d = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=-1)
        los = np.where(d <= self._range_m, self._los_fn(pos), 0.0)  # beyond range: never one shard
        comps = components(pos, list(range(self.n)), self._range_m)

        def shard(los, speed, nodes, _scores):
            return shard_nodes(los, speed, nodes, rep, cfg, flat=False, max_size=None)

        sh = plan_shards(
            comps, los, speed, shard, scores=None, min_size=3 * cfg.shard_f + 1
        ).sharding
        sh = _within_range(sh, d <= self._range_m, 3 * cfg.shard_f + 1)
        self.plans[r] = sh
        self._near[r] = d <= self._range_m
        self.mine[r] = sh.shard_of().get(self.node)
        self.first[r + 1] = self.first_height(r) + len(sh.shards)
        return sh

    def first_height(self, r: int) -> int:
        h = self.first.get(r)
        if h is None:
            prev = self.plan(r - 1)
            if prev is None:
                raise RuntimeError(f"round {r - 1} has no shard map yet")
            h = self.first[r]
        return h

    # ------------------------------------------------------------- transactions

    def sign(self, tx: Tx) -> None:
        """Queue one of this node's own transactions (signed here)."""
        signed = tx.signed(self.me)
        self.pool[tx_hash(signed)] = signed
        self.mempool.setdefault(tx_hash(signed), signed)

    def _on_tx(self, m: TxOffer) -> None:
        if len(self.mempool) >= MAX_MEMPOOL:
            return
        try:
            tx = decode_tx(m.raw)
        except TxError:
            return
        if verify_tx(tx, self.membership):
            self.mempool.setdefault(tx_hash(tx), tx)

    def _forget(self, batch: Batch) -> None:
        for raw in batch.txs:
            h = tx_hash(decode_tx(raw))
            self.pool.pop(h, None)
            self.mempool.pop(h, None)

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
        return self._count(self._start_due(now))

    def _start_due(self, now: float) -> list:
        out: list = []
        for r in sorted(self.due):
            sh = self.plan(r)
            if sh is None:
                break
            self.due.discard(r)
            s = self.mine[r]
            if s is None:  # in a component too small for a shard: this round waits
                for msg in self.early.pop(r, []):
                    out += self._message(msg, now)
                continue
            self.shard_of_round[r] = s
            for m in sh.shards[s]:
                if m != self.node:
                    out += [
                        Send(m, TxOffer(self.node, tx.to_bytes()), now) for tx in self.pool.values()
                    ]
            at = max(now, self.round_start[r] + PROPOSE_LAG_S)
            out.append(Timer(at, ("propose", r)))
        return out

    def _propose(self, r: int, now: float) -> list:
        sh = self.plans[r]
        s = self.shard_of_round.get(r)
        if s is None or (r, s) <= self._last[2:]:
            return []  # its block is on the ledger already (this node caught up by sync)
        members = sh.shards[s]
        mine = set(members)
        txs = sorted(
            (t for t in self.mempool.values() if t.signer in mine), key=lambda t: t.encode()
        )
        time_ms = int(round(self.round_start[r] * 1000))
        batch = Batch(r, s, len(members), time_ms, tuple(t.to_bytes() for t in txs))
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
                out += self._send_all(o.to, o.msg, now)
        h = self.inst[r]
        if h.decided is not None and r not in self._handlers_done:
            self._handlers_done.add(r)
            self.stats.view_changes += h.pbft.stats.view_changes
            out += self._decided(h.decided, now, own=True)
        return out

    def _send_all(self, to, msg, now: float) -> list:
        if getattr(msg, "batch", None) is not None or getattr(msg, "cert", None) is not None:
            self._objects += 1
            msg = Framed(msg, self._objects)
        return [Send(n, msg, now) for n in to if n != self.node]

    def _count(self, out: list) -> list:
        """Account the consensus messages among `out` (block sync's are the replica's)."""
        for o in out:
            if not isinstance(o, Send):
                continue
            m = o.msg.msg if isinstance(o.msg, Framed) else o.msg
            if isinstance(m, TxOffer):
                size = 4 + len(m.raw)
            elif isinstance(m, OrderVote | CheckpointVote):
                size = CertVote.wire_bytes()
            elif hasattr(m, "inst"):
                size = m.wire_bytes()
            else:
                continue
            self.stats.msgs += 1
            self.stats.bytes += size
            if self._rate is not None:
                self.stats.energy_j += self._p_tx_w * 8.0 * size / max(self._rate[o.to], 1.0)
        return out

    def _decided(self, d: Decided, now: float, own: bool) -> list:
        """A decision this node holds now (its own replica's, or one it was sent)."""
        key = d.inst
        if key in self.decisions or key <= self._last[2:]:
            return []  # held already, or its block is on the ledger
        self.decisions[key] = d
        self._forget(d.batch)
        out: list = []
        r, s = key
        members = self.plans[r].shards[s]
        if own:
            self.stats.validated += len(d.batch.txs)
            if self.node in members[: fault_bound(len(members)) + 1]:
                out += self._send_all([j for j in range(self.n) if j not in members], d, now)
        out += self._send_all(self.relay_children(key), d, now)
        return out + self.advance(now)

    def relay_children(self, inst: tuple[int, int]) -> list[int]:
        """The nodes this node passes shard `inst`'s decision and block on to: a broadcast
        tree over the radio-range graph of the round's positions (committed data, so every node
        draws the same tree), rooted at the shard's f+1 senders — a node that hears no sender
        gets it from the lowest-id node of the layer before it that it hears."""
        got = self._relays.get(inst)
        if got is not None:
            return got
        r, s = inst
        near, members = self._near[r], self.plans[r].shards[inst[1]]
        src = list(members[: fault_bound(len(members)) + 1])
        seen = set(members)
        layer = [j for j in range(self.n) if j not in seen and near[src, j].any()]
        seen |= set(layer)
        mine: list[int] = []
        while layer:
            nxt = []
            for k in range(self.n):
                if k in seen:
                    continue
                heard = [p for p in layer if near[p, k]]
                if heard:
                    nxt.append(k)
                    if min(heard) == self.node:
                        mine.append(k)
            seen |= set(nxt)
            layer = nxt
        self._relays[inst] = mine
        return mine

    # ------------------------------------------------------------- messages and timers

    def on_timer(self, key: tuple, now: float) -> list:
        kind, r = key
        if kind == "propose":
            return self._count(self._propose(r, now))
        if kind == "order":
            return self._count(self._order_wait(r, now))
        h = self.inst.get(r)
        return [] if h is None else self._count(self._pbft(r, h.on_timer(key, now), now))

    def on_message(self, msg: Any, now: float) -> list:
        return self._count(self._message(msg, now))

    def _message(self, msg: Any, now: float) -> list:
        if isinstance(msg, TxOffer):
            self._on_tx(msg)
            return []
        if isinstance(msg, OrderVote | CheckpointVote):
            return self._on_vote(msg, now)
        inst = getattr(msg, "inst", None)
        if inst is None:
            return []
        r, s = inst
        sh = self.plans.get(r)
        if sh is None or self.mine[r] == s:
            if r in self.inst:
                return self._pbft(r, self.inst[r].on_message(msg, now), now)
            box = self.early.setdefault(r, [])  # a round this node has not started yet
            if len(box) < MAX_EARLY and len(self.early) <= 4 * LAG_ROUNDS:
                box.append(msg)
            return []
        if isinstance(msg, Decided) and self._valid_decision(msg, sh):
            return self._decided(msg, now, own=False)
        return []

    def _valid_decision(self, d: Decided, sh: Sharding) -> bool:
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
            nid in members and self.membership.verify(nid, sig, msg) for nid, sig in d.qc
        )

    # ------------------------------------------------------------- the order

    def advance(self, now: float) -> list:
        """Extend the chain of known decisions; sign ORDER / CHECKPOINT where this node is a
        member; place what is certified."""
        out: list = []
        height, prev, r, s = self.tip
        while True:
            sh = self.plan(r)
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
            self.slots[height] = _Slot((r, s), members, block)
            self.by_inst[(r, s)] = height
            height, prev, s = height + 1, block.hash, s + 1
        self.tip = (height, prev, r, s)
        for h in sorted(self.slots):
            out += self._work(h, now)
        return out

    def _work(self, h: int, now: float) -> list:
        slot = self.slots[h]
        out: list = []
        if self.node not in slot.members or slot.placed:
            return out
        peers = [m for m in slot.members if m != self.node]
        if not slot.voted:
            slot.voted = True
            sig = self.me.sign(slot.block.order_bytes())
            slot.orders.setdefault(slot.block.hash, {})[self.node] = sig
            vote = OrderVote(slot.inst, slot.block.view, slot.block.hash, self.node, sig)
            out += [Send(m, vote, now) for m in peers]
            out.append(Timer(now + ORDER_WAIT_S, ("order", h)))
            for v in self.pending_votes.pop(slot.inst, []):
                self._record_vote(v)
        q = quorum(len(slot.members))
        sigs = slot.orders.get(slot.block.hash, {})
        if len(sigs) < q:
            return out
        cp = None
        if checkpoint_due(self.cfg, h):
            if self.replica.height != h:
                return out  # the state digest needs every earlier block applied here
            digest = self._state_after(slot.block)
            if not slot.cp_voted:
                slot.cp_voted = True
                sig = self.me.sign(checkpoint_bytes(h, slot.block.hash, digest))
                slot.cps.setdefault(digest, {})[self.node] = sig
                out += [Send(m, CheckpointVote(h, digest, self.node, sig), now) for m in peers]
            cps = slot.cps.get(digest, {})
            if len(cps) < q:
                return out
            cp = Checkpoint(h, slot.block.hash, digest, tuple(sorted(cps.items()))[:q])
        block = dataclasses.replace(slot.block, order_sigs=tuple(sorted(sigs.items()))[:q])
        entry = LedgerEntry(block, cp)
        slot.placed = True
        self.stats.blocks_certified += 1
        self.replica.seed(entry)
        if self.node in slot.members[: fault_bound(len(slot.members)) + 1]:
            # every node outside the shard, and the members whose ORDER vote never came (they
            # lack an earlier decision, so they cannot certify the block themselves)
            others = [j for j in range(self.n) if j not in slot.members or j not in sigs]
            out += self.replica.push(entry, others, now)
        return out

    def _order_wait(self, h: int, now: float) -> list:
        """No order certificate yet for height h: the members whose ORDER vote is missing
        probably lack a decision of an earlier height (its senders may be out of their range),
        so this node sends them every decision it holds below h, and looks again later."""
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
                out += self._send_all(missing, d, now)
        return out + [Timer(now + 4 * ORDER_WAIT_S, ("order", h))]

    def _state_after(self, block: Block) -> bytes:
        contract = copy.deepcopy(self.replica.replay.contract)
        contract.execute([decode_tx(t) for t in block.batch.txs], block.height)
        return contract.state_digest()

    def _on_vote(self, v: OrderVote | CheckpointVote, now: float) -> list:
        if isinstance(v, CheckpointVote):
            slot = self.slots.get(v.height)
            if slot is None or v.sender not in slot.members:
                return []
            if self.membership.verify(
                v.sender, v.sig, checkpoint_bytes(v.height, slot.block.hash, v.state_digest)
            ):
                slot.cps.setdefault(v.state_digest, {})[v.sender] = v.sig
            return self._work(v.height, now)
        h = self.by_inst.get(v.inst)
        if h is None:
            box = self.pending_votes.setdefault(v.inst, [])
            if len(box) < 2 * MAX_EARLY and len(self.pending_votes) <= 64:
                box.append(v)
            return []
        self._record_vote(v)
        return self._work(h, now) if h in self.slots else []

    def _record_vote(self, v: OrderVote) -> None:
        h = self.by_inst[v.inst]
        slot = self.slots.get(h)
        if slot is None or v.sender not in slot.members:
            return  # placed here already, or not a member's
        prev = slot.block.prev_hash
        if self.membership.verify(v.sender, v.sig, order_bytes(h, prev, v.block_hash)):
            slot.orders.setdefault(v.block_hash, {})[v.sender] = v.sig

    # ------------------------------------------------------------- the ledger grew

    def _on_append(self, entry: LedgerEntry) -> None:
        """The replica appended `entry` (from consensus or a peer): note its position reports;
        at a round's last block, keep what the shard map of round r + LAG_ROUNDS derives from."""
        b = entry.block.batch
        self._last = (entry.height, entry.block.hash, b.round, b.shard)
        if self.mine.get(b.round) == b.shard:
            self._own.append(b.round)  # this node's own transactions of the round are in
        if b.round in self._near:
            self._to_relay.append(entry)
        pos, speed, since = self._reported
        for raw in b.txs:
            tx = decode_tx(raw)
            if isinstance(tx, PositionTx) and tx.node < self.n and tx.round > since[tx.node]:
                pos[tx.node] = (tx.x_m, tx.y_m, tx.z_m)
                speed[tx.node], since[tx.node] = tx.speed_mps, tx.round
        sh = self.plan(b.round)
        if sh is None or b.shard != len(sh.shards) - 1:
            return
        r = b.round
        while True:
            self.snap[r] = (np.array(self.replica.score, copy=True), pos.copy(), speed.copy())
            self.snap.pop(r - 4 * LAG_ROUNDS, None)
            nxt = self.plan(r + 1)
            if nxt is None or nxt.shards:
                break
            r += 1  # a round without shards ends where the one before it did

    def _prune(self) -> None:
        """Forget what the ledger holds now: placed heights, their decisions and the replicas
        of rounds before the last one placed (a decided replica still answers view changes
        while its round is the newest placed)."""
        height, last_round = self.replica.height, self._last[2]
        for h in [x for x in self.slots if x < height]:
            self.slots.pop(h)
        for key in [k for k, h in self.by_inst.items() if h < height]:
            self.by_inst.pop(key)
            self._relays.pop(key, None)
            self.decisions.pop(key, None)
            self.pending_votes.pop(key, None)
        for r in [r for r in self.inst if r < last_round]:
            self.inst.pop(r)
            self.shard_of_round.pop(r, None)
        for r in [r for r in self._near if r < last_round - LAG_ROUNDS]:
            self._near.pop(r)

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
            height, head, r, s = self._last
            if height + 1 > self.tip[0]:  # the ledger is ahead of the decisions held here
                self.tip = (height + 1, head, r, s + 1)
            relay, self._to_relay = self._to_relay, []
            for e in relay:  # pass blocks down the same tree as their decisions
                kids = self.relay_children((e.block.batch.round, e.block.batch.shard))
                if kids:
                    out += self.replica.push(e, kids, now)
            self._prune()
            out += self._start_due(now) + self.advance(now)
        return self._count(out)


__all__ = [
    "LAG_ROUNDS",
    "PROPOSE_LAG_S",
    "CheckpointVote",
    "ConsensusNode",
    "Framed",
    "OrderVote",
    "TxOffer",
]
