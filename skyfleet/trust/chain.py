"""`TrustLayer`: the facade the simulator calls — one object per episode.

Per slot the simulator hands it signed transactions (`submit`, or the `commit_offload` /
`record_offload` helpers that sign with the node keys the layer holds for the agents). Every
block interval it calls `step(now_s, pos_enu_m, speed_mps)`: the layer re-shards by A2A LoS
probability, runs one real SS-PBFT instance per shard over the in-memory network (link rate,
delay and outage from the A2A channel at these positions), disseminates each committed batch
with its QC to the other shards, appends the batches to the ledger in shard order, executes
the reputation contract on them and checkpoints every K blocks. The returned `BlockReport`
carries what was really sent (messages, bytes, attempts), the measured T_BC and the per-node
E_BC, so the simulator takes latency and energy from the protocol, not from a formula.

With `range_m` set (e.g. `CommsConfig.a2a_range_m`) `step` also handles partitions itself
(paper Sec. III-E, "checkpoint-based fast synchronization"): the connectivity components at
these positions each run consensus on their own side chain (`sync.ChainView` based at the
ledger's latest checkpoint; components under 3f+1 wait), reconnecting components merge their
side chains with `sync.merge_partitions`, reconnected nodes fast-sync from their latest stable
checkpoint, and once the swarm is one component the merged blocks are written to the ledger.
"""

from __future__ import annotations

import copy
import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TypeVar

import numpy as np

# trust takes from comms the A2A channel (rate, outage, LoS, distance) that times every message
from skyfleet.comms.channel import SPEED_OF_LIGHT_MPS, A2AChannel
from skyfleet.config import CommsConfig, TrustConfig
from skyfleet.trust.audit import CommittedParams, commitment
from skyfleet.trust.blocks import GENESIS_PREV, Batch, Block, fault_bound
from skyfleet.trust.certify import Certifier, checkpoint_due, quorum_signers, vote_messages
from skyfleet.trust.contract import ReputationContract
from skyfleet.trust.driver import Colluder, DoubleVoter, Handler, ShardRun, Silent
from skyfleet.trust.genesis import make_genesis
from skyfleet.trust.identity import Membership
from skyfleet.trust.keys import (
    DETERMINISTIC_KEYS,
    admit_everywhere,
    genesis_nonce,
    make_consortium,
    rejoin,
)
from skyfleet.trust.ledger import Ledger
from skyfleet.trust.network import Link, LinkModel, SimNetwork
from skyfleet.trust.pbft import Decided, PbftInstance
from skyfleet.trust.sharding import Sharding, components, greedy_shards
from skyfleet.trust.sync import ChainView, merge_partitions
from skyfleet.trust.tx import (
    PRICE_SCALE,
    CommitmentTx,
    OffloadRecord,
    Tx,
    decode_tx,
    tx_hash,
    verify_tx,
)

__all__ = [
    "DETERMINISTIC_KEYS",
    "SPEED_OF_LIGHT_MPS",
    "VIEW_TIMEOUT_S",
    "BlockReport",
    "LinkFn",
    "TrustLayer",
    "channel_link_fn",
    "make_consortium",
]

_TxT = TypeVar("_TxT", CommitmentTx, OffloadRecord)
VIEW_TIMEOUT_S = 0.25
"""First-view PBFT timeout, s (doubles per view). Not a TrustConfig field yet."""

LinkFn = Callable[[np.ndarray, np.random.Generator], tuple[LinkModel, np.ndarray]]
"""(pos_enu_m (N, 3), rng) -> (per-pair link model, (N, N) A2A LoS probability)."""


def channel_link_fn(comms: CommsConfig, trust: TrustConfig, p_tx_w: float | None = None) -> LinkFn:
    """Link model from `skyfleet.comms.channel.A2AChannel`: Shannon rate, Eq. 15 outage
    against R_min, propagation delay d/c, and the ITU-R P.1410 LoS probability. The returned
    function carries `range_m` = `comms.a2a_range_m` (pass it to `TrustLayer(range_m=…)` to
    turn on automatic partition handling)."""
    chan = A2AChannel(comms)
    p = comms.p_tx_max_w if p_tx_w is None else p_tx_w

    def make(pos: np.ndarray, rng: np.random.Generator) -> tuple[LinkModel, np.ndarray]:
        s = chan.sample(pos, rng)
        rate = chan.rate_bps(s, p)
        p_out = chan.outage_probability(s, p, trust.r_min_bps)
        delay = s.dist_m / SPEED_OF_LIGHT_MPS
        los = chan.los_probability(pos)

        def link(src: int, dst: int, now: float) -> Link:
            return Link(
                float(rate[src, dst]), float(delay[src, dst]), float(min(p_out[src, dst], 0.999)), p
            )

        return link, los

    make.range_m = comms.a2a_range_m  # type: ignore[attr-defined]
    return make


@dataclass
class BlockReport:
    """What one block interval produced."""

    round: int
    shards: tuple[tuple[int, ...], ...]
    blocks: list[Block]
    txs_committed: int
    msgs: int
    attempts: int
    bytes: int
    t_bc_s: float
    """Measured latency from the round's start to the last committed batch reaching every
    node (consensus + dissemination), s; nan if nothing committed."""
    commit_latency_s: list[float]
    """Per committed shard: start → quorum commit at its last honest member, s."""
    e_bc_j: np.ndarray
    """Per node: E_comp^BC × transactions validated + radio energy of every attempt, J."""
    view_changes: int
    failed_shards: int
    relaxed: tuple[int, ...] = ()
    rejected: int = 0
    partitions: tuple[tuple[int, ...], ...] = ()
    """Connectivity components this round (one of all nodes when `range_m` is None)."""
    block_partition: tuple[int, ...] = ()
    """Per block in `blocks`: index of the component (in `partitions`) that committed it."""
    waiting: tuple[int, ...] = ()
    """Nodes in components smaller than 3f+1: no consensus, their transactions wait."""
    merged: bool = False
    """Side chains were merged this round (components reconnected)."""
    healed_blocks: int = 0
    """Merged side blocks written to the ledger this round (the swarm is whole again)."""
    synced_blocks: int = 0
    """Blocks fetched by fast sync this round, summed over the reconnected nodes."""
    synced_per_node: dict[int, int] = field(default_factory=dict)


@dataclass(frozen=True)
class _ShardPlan:
    """How one block interval is sharded."""

    sharding: Sharding
    shard_comp: tuple[int, ...]
    """Per shard: index of its connectivity component."""
    comp_of: dict[int, int]
    waiting: tuple[int, ...]


@dataclass
class _Collected:
    """What the shards of one block interval decided and cost."""

    validated: np.ndarray
    blocks: list[Block] = field(default_factory=list)
    latencies: list[float] = field(default_factory=list)
    block_comp: list[int] = field(default_factory=list)
    failed: int = 0
    t_done: float = 0.0


@dataclass
class TrustLayer:
    """The consortium chain of one episode (see module docstring)."""

    n: int
    cfg: TrustConfig
    seed: int
    link_fn: LinkFn | None = None
    ledger_path: str = ":memory:"
    adversary: dict[int, str] = field(default_factory=dict)
    """Byzantine consensus behaviour per node: 'silent', 'double' or 'collude'."""
    flat: bool = False
    """One shard of all nodes (plain PBFT, the baseline of the scaling benchmark)."""
    max_shard_size: int | None = None
    view_timeout_s: float = VIEW_TIMEOUT_S
    weighted_feedback: bool = True
    range_m: float | None = None
    """A2A range for partition detection (`CommsConfig.a2a_range_m`, also
    `channel_link_fn(...).range_m`); None = the swarm is never partitioned (as before)."""
    keys: str | None = None
    """Where the consortium's keys come from: None — fresh from the OS CSPRNG; a directory —
    the key store there (created with fresh keys if empty); "deterministic-test-keys" — keys
    derived from `seed`, for reproducible tests only (anyone who knows the seed has them)."""

    def __post_init__(self) -> None:
        self.rng = np.random.default_rng(np.random.SeedSequence([self.seed, 0x7255]))
        self.consortium = make_consortium(self.n, self.seed, self.keys)
        self.certifier = Certifier(self.consortium)
        nonce = genesis_nonce(self.consortium, self.seed)
        self.genesis = make_genesis(
            self.consortium, self.cfg, self.n, nonce, weighted_feedback=self.weighted_feedback
        )
        self.membership = self.consortium.membership()
        self.ledger = Ledger.create(self.ledger_path, self.genesis)
        self.contract = ReputationContract(self.n, self.cfg, weighted=self.weighted_feedback)
        if self.link_fn is None:
            self.link_fn = channel_link_fn(CommsConfig(), self.cfg)
        self.mempool: dict[bytes, Tx] = {}
        self.round = 0
        self.decisions: list[tuple[int, object, bytes]] = []
        self.totals = {
            "blocks": 0,
            "txs": 0,
            "msgs": 0,
            "bytes": 0,
            "view_changes": 0,
            "partitions": 0,
            "merges": 0,
            "synced_blocks": 0,
        }
        # partition mode: the ledger keeps the common prefix; each component's side chain is
        # a ChainView based at the ledger's latest checkpoint (`_stable`)
        self._stable: tuple[int, bytes, ReputationContract] = (
            -1,
            GENESIS_PREV,
            copy.deepcopy(self.contract),
        )
        self._fork: ChainView | None = None
        self._sides: list[tuple[tuple[int, ...], ChainView]] | None = None

    # -- transactions ----------------------------------------------------------------------

    @property
    def reputation(self) -> np.ndarray:
        """On-chain fused reputation indexed by node id, (≥ n,) — changed only by committed
        transactions (longer than n once a node has rejoined under a new id). During a
        partition: the view of the largest component (ties: lowest id)."""
        if self._sides:
            comp, view = max(self._sides, key=lambda cv: (len(cv[0]), -min(cv[0])))
            return view.contract.score
        return self.contract.score

    @property
    def partitioned(self) -> bool:
        return self._sides is not None

    def submit(self, tx: Tx) -> bool:
        """Queue a signed transaction; an outsider's or a forged one is rejected (counted in
        `membership.rejected`)."""
        if not verify_tx(tx, self.membership):
            return False
        self.mempool.setdefault(tx_hash(tx), tx)
        return True

    def commit_offload(
        self,
        slot: int,
        requester: int,
        provider: int,
        task_id: int,
        price: float,
        params: CommittedParams,
        salt: bytes,
    ) -> CommitmentTx:
        """The provider's signed commitment at the offloading decision (queued)."""
        tx = CommitmentTx(
            slot,
            requester,
            provider,
            task_id,
            int(round(price * PRICE_SCALE)),
            commitment(params, salt),
        )
        return self.sign_and_submit(tx)

    def record_offload(
        self,
        slot: int,
        requester: int,
        provider: int,
        task_id: int,
        price: float,
        *,
        result_hash: bytes,
        success: bool,
        deadline_met: bool,
        hash_ok: bool,
        params: CommittedParams,
        salt: bytes,
        cycles: float,
        t_compute_s: float,
    ) -> OffloadRecord:
        """The requester's signed record + feedback + audit opening after completion (queued)."""
        tx = OffloadRecord(
            slot,
            requester,
            provider,
            task_id,
            int(round(price * PRICE_SCALE)),
            result_hash,
            success,
            deadline_met,
            hash_ok,
            params.f_alloc_hz,
            params.p_tx_w,
            salt,
            cycles,
            t_compute_s,
        )
        return self.sign_and_submit(tx)

    def sign_and_submit(self, tx: _TxT) -> _TxT:
        """Sign `tx` with its signer's key (held for the agents) and queue it."""
        signed = tx.signed(self.consortium.identities[tx.signer])
        self.submit(signed)
        return signed

    def whitewash(self, old_id: int) -> int:
        """An insider rejoins under a new identity: old id revoked, the new id starts at
        min(R_init, old reputation) (`ReputationContract.admit_new`)."""
        new_id = rejoin(
            self.consortium, self.membership, self.ledger, self.genesis.chain_id, self.seed, old_id
        )
        held = [self.contract, self._stable[2]]
        for view in ([self._fork] if self._fork else []) + [v for _, v in self._sides or []]:
            held += view.contracts()
        admit_everywhere(held, new_id, old_id)  # during a partition every side admits it
        return new_id

    # -- one block interval ----------------------------------------------------------------

    def shard(
        self,
        los_prob: np.ndarray,
        speed_mps: np.ndarray,
        nodes: list[int] | None = None,
        reputation: np.ndarray | None = None,
    ) -> Sharding:
        ids = self.consortium.identities if nodes is None else nodes
        alive = np.array(sorted(i for i in ids if i < los_prob.shape[0]))
        rep = self.reputation if reputation is None else reputation
        if self.flat:
            order = sorted(alive.tolist(), key=lambda j: (-rep[j], speed_mps[j], j))
            return Sharding((tuple(order),), ())
        return greedy_shards(
            los_prob,
            rep,
            speed_mps,
            f=self.cfg.shard_f,
            p_th=self.cfg.p_th_shard,
            max_size=self.max_shard_size,
            nodes=alive,
        )

    def step(
        self,
        now_s: float,
        pos_enu_m: np.ndarray,
        speed_mps: np.ndarray | None = None,
        *,
        nodes: list[int] | None = None,
    ) -> BlockReport:
        """One block interval. `pos_enu_m` (N, 3) and `speed_mps` (N,) index nodes by id;
        `nodes` restricts consensus to a subset (the nodes reachable on one side of a
        partition, say); the others neither vote nor receive.

        With `range_m` set the layer finds the connectivity components itself: each
        component of ≥ 3f+1 nodes runs its own consensus on its own side chain (the ledger
        keeps the common prefix), smaller ones wait; when components reconnect their side
        chains are merged (`sync.merge_partitions`), and once the swarm is whole again the
        merged blocks are written to the ledger. `nodes` then restricts the nodes present."""
        pos = np.asarray(pos_enu_m, float)
        speed = np.zeros(pos.shape[0]) if speed_mps is None else np.asarray(speed_mps, float)
        link_fn = self.link_fn
        if link_fn is None:
            raise RuntimeError("TrustLayer.link_fn is unset (it is filled in by __post_init__)")
        link, los = link_fn(pos, self.rng)
        comps = self._components(pos, los, nodes)
        merged, synced, healed = self._regroup(comps)
        plan = self._shard(comps, los, speed)
        r = self.round
        self.round += 1
        net = SimNetwork(link, self.rng)
        handlers = self._replicas(r, plan.sharding, int(round(now_s * 1000)))
        run = ShardRun(net, handlers)
        run.start(0.0)
        run.run(self.cfg.block_interval_s)
        out = self._collect(r, plan, handlers, link, net, pos.shape[0])
        net.clear()
        for blk in out.blocks:
            for raw in blk.batch.txs:
                self.mempool.pop(tx_hash(decode_tx(raw)), None)
        e = out.validated * self.cfg.e_validation_j
        for node, ej in net.acct.energy_j.items():
            if node < e.size:
                e[node] += ej
        acct = net.acct
        n_tx = sum(len(b.batch.txs) for b in out.blocks)
        view_changes = sum(h.pbft.stats.view_changes for hs in handlers.values() for h in hs)
        self.totals["blocks"] += len(out.blocks)
        self.totals["txs"] += n_tx
        self.totals["msgs"] += acct.msgs
        self.totals["bytes"] += acct.bytes
        self.totals["view_changes"] += view_changes
        return BlockReport(
            round=r,
            shards=plan.sharding.shards,
            blocks=out.blocks,
            txs_committed=n_tx,
            msgs=acct.msgs,
            attempts=acct.attempts,
            bytes=acct.bytes,
            t_bc_s=out.t_done if out.blocks else math.nan,
            commit_latency_s=out.latencies,
            e_bc_j=e,
            view_changes=view_changes,
            failed_shards=out.failed,
            relaxed=plan.sharding.relaxed,
            rejected=self.membership.rejected,
            partitions=comps,
            block_partition=tuple(out.block_comp),
            waiting=plan.waiting,
            merged=merged,
            healed_blocks=healed,
            synced_blocks=sum(synced.values()),
            synced_per_node=synced,
        )

    # -- the phases of one block interval --------------------------------------------------

    def _components(self, pos, los, nodes) -> tuple[tuple[int, ...], ...]:
        """The connectivity components of the nodes present (one of all without `range_m`)."""
        ids = self.consortium.identities if nodes is None else nodes
        alive = sorted(i for i in ids if i < los.shape[0])
        if self.range_m is None:
            return (tuple(alive),)
        return components(pos, alive, self.range_m)

    def _shard(self, comps, los, speed) -> _ShardPlan:
        """Shard every component of ≥ 3f+1 nodes (smaller ones wait) by its own reputations."""
        sides = self._sides
        min_size = 3 * self.cfg.shard_f + 1
        shard_list: list[tuple[int, ...]] = []
        shard_comp: list[int] = []
        relaxed: list[int] = []
        waiting: list[int] = []
        for ci, comp in enumerate(comps):
            if self.range_m is not None and len(comp) < min_size:
                waiting += comp
                continue
            rep = sides[ci][1].contract.score if sides is not None else None
            sh = self.shard(los, speed, list(comp), reputation=rep)
            shard_list += sh.shards
            shard_comp += [ci] * len(sh.shards)
            relaxed += sh.relaxed
        sharding = Sharding(tuple(shard_list), tuple(sorted(relaxed)))
        comp_of = {j: ci for ci, comp in enumerate(comps) for j in comp}
        return _ShardPlan(sharding, tuple(shard_comp), comp_of, tuple(sorted(waiting)))

    def _replicas(self, r: int, sharding: Sharding, time_ms: int) -> dict[int, list[Handler]]:
        """One PBFT replica per member and shard; each shard's proposal holds the mempool's
        transactions of its signers, ordered by content (not hash: no number may depend on
        key bytes)."""
        shard_of = sharding.shard_of()
        per_shard: list[list[bytes]] = [[] for _ in sharding.shards]
        for tx in sorted(self.mempool.values(), key=lambda t: t.encode()):
            s = shard_of.get(tx.signer)
            if s is not None:
                per_shard[s].append(tx.to_bytes())
        kinds = {"silent": Silent, "double": DoubleVoter, "collude": Colluder}
        handlers: dict[int, list[Handler]] = {}
        for s, members in enumerate(sharding.shards):
            batch = Batch(r, s, len(members), time_ms, tuple(per_shard[s]))
            for m in members:
                inst = PbftInstance(
                    self.consortium.identities[m],
                    (r, s),
                    members,
                    self.membership,
                    batch,
                    view_timeout_s=self.view_timeout_s,
                )
                handlers[m] = [kinds.get(self.adversary.get(m, ""), Handler)(inst)]
        return handlers

    def _collect(
        self, r: int, plan: _ShardPlan, handlers, link, net: SimNetwork, n_nodes: int
    ) -> _Collected:
        """Per shard: the honest decision (all honest agree — see the safety tests), its
        dissemination by f+1 members to the other nodes of the component, and its block."""
        out = _Collected(validated=np.zeros(n_nodes))
        shard_of = plan.sharding.shard_of()
        for s, members in enumerate(plan.sharding.shards):
            done = self._decided(r, s, members, handlers)
            if not done:
                out.failed += 1
                continue
            dec = done[0][1]
            t_commit = max(h_at for _, _, h_at in done)
            out.latencies.append(t_commit)
            out.validated[list(members)] += len(dec.batch.txs)
            mine = set(members)
            comp = plan.comp_of[members[0]]
            outsiders = [j for j in shard_of if j not in mine and plan.comp_of[j] == comp]
            t_dis = t_commit
            for h, _, h_at in done[: fault_bound(len(members)) + 1]:
                for j in outsiders:
                    ln = link(h.node_id, j, t_commit)
                    net.send(h.node_id, j, dec, h_at, dec.wire_bytes())
                    t_dis = max(t_dis, net.busy_until[h.node_id] + ln.delay_s)
            out.t_done = max(out.t_done, t_dis)
            if self._sides is None:
                out.blocks.append(self._append(dec, members, handlers, net, t_commit))
            else:
                view = self._sides[plan.shard_comp[s]][1]
                out.blocks.append(self._append_side(view, dec, members, net, t_commit))
            out.block_comp.append(plan.shard_comp[s])
        return out

    def _decided(self, r: int, s: int, members, handlers) -> list[tuple[Handler, Decided, float]]:
        """(handler, decision, decision time) of each honest member of shard `s` that decided;
        every decision goes to `self.decisions` for the safety checker."""
        done: list[tuple[Handler, Decided, float]] = []
        for h in (h for m in members for h in handlers[m] if not h.byzantine):
            if h.decided is None:
                continue
            if h.pbft.decided_at is None:
                raise RuntimeError(f"node {h.node_id} decided {(r, s)} without a decision time")
            done.append((h, h.decided, h.pbft.decided_at))
        for h, h_dec, _ in done:
            self.decisions.append((h.node_id, (r, s), h_dec.batch.digest))
        return done

    def _append(self, dec: Decided, members, handlers, net: SimNetwork, t: float) -> Block:
        """Place a decided batch at the next height: the shard's honest quorum signs its order
        certificate (and, every K blocks, the checkpoint), then it goes to the ledger."""
        height = self.ledger.head_height + 1
        block = Block(
            height,
            self.ledger.head_hash,
            dec.batch,
            dec.view,
            members[dec.view % len(members)],
            dec.qc,
        )
        signers = quorum_signers(members, lambda m: not handlers[m][0].byzantine)
        vote_messages(members, net, t)  # ORDER
        block = self.certifier.order(block, signers)
        self.contract.execute([decode_tx(raw) for raw in dec.batch.txs], height)
        cp = None
        if checkpoint_due(self.cfg, height):
            digest = self.contract.state_digest()
            cp = self.certifier.checkpoint(height, block.hash, digest, signers)
            vote_messages(members, net, t)  # CHECKPOINT
        self.ledger.append(block, cp)
        if cp is not None and self.range_m is not None:
            self._stable = (height, block.hash, copy.deepcopy(self.contract))
        return block

    # -- partitions ------------------------------------------------------------------------

    def _append_side(self, view: ChainView, dec: Decided, members, net: SimNetwork, t: float):
        """A side's committed batch goes onto its side chain (verified + executed there)."""
        block = Block(
            view.height,
            view.head_hash,
            dec.batch,
            dec.view,
            members[dec.view % len(members)],
            dec.qc,
        )
        view.append(block)
        if checkpoint_due(self.cfg, block.height):
            vote_messages(members, net, t)  # CHECKPOINT (the side chain made it on append)
        return block

    def _fork_view(self) -> ChainView:
        """The common prefix as a view: based at the ledger's latest checkpoint, holding the
        ledger blocks above it."""
        view = ChainView(
            self.membership, self.cfg, self.n, base=self._stable, weighted=self.weighted_feedback
        )
        for b in self.ledger.blocks_from(self._stable[0] + 1):
            view.append(b)
        return view

    def _regroup(self, comps: tuple[tuple[int, ...], ...]) -> tuple[bool, dict[int, int], int]:
        """Map this round's components onto side chains: split a side whose nodes fell into
        several components (each gets a copy), merge the sides that meet in one component,
        and write the merged chain to the ledger when one component remains.
        Returns (merged, {node: blocks fetched by fast sync}, blocks written at heal)."""
        if self.range_m is None or (self._sides is None and len(comps) <= 1):
            return False, {}, 0
        if self._sides is None:
            self._fork = self._fork_view()
            self._sides = [(tuple(sorted(self.consortium.identities)), self._fork.copy())]
        assert self._fork is not None
        old = self._sides
        side_of = {j: i for i, (mem, _) in enumerate(old) for j in mem}
        users = Counter(o for comp in comps for o in {side_of.get(j, -1) for j in comp})
        self.totals["partitions"] += sum(1 for o, u in users.items() if o >= 0 and u > 1)
        fork = self._fork

        def view_of(o: int) -> ChainView:
            return fork if o < 0 else old[o][1]

        new: list[tuple[tuple[int, ...], ChainView]] = []
        merged = False
        synced: dict[int, int] = {}
        for comp in comps:
            olds = sorted({side_of.get(j, -1) for j in comp})
            if len(olds) == 1:
                o = olds[0]
                view = view_of(o) if o >= 0 and users[o] == 1 else view_of(o).copy()
            else:
                sides = [
                    (view_of(o).blocks, [j for j in comp if side_of.get(j, -1) == o]) for o in olds
                ]
                view, _ = merge_partitions(fork, sides)
                merged = True
                self.totals["merges"] += 1
                for o in olds:
                    _, fetched = view_of(o).sync_plan(view)
                    for j in comp:
                        if side_of.get(j, -1) == o:
                            synced[j] = fetched
            new.append((comp, view))
        self._sides = new
        self.totals["synced_blocks"] += sum(synced.values())
        healed = 0
        if len(comps) == 1:
            healed = self._heal(*new[0])
            self._sides = self._fork = None
        return merged, synced, healed

    def _heal(self, comp: tuple[int, ...], view: ChainView) -> int:
        """Write the merged chain above the ledger head to the ledger; the checkpoints in it
        are signed by a quorum of the (honest) reconnected nodes, which all re-executed it.
        The contract becomes the merged chain's: the checkpoint snapshot re-executed on
        the merged block order."""
        head = self.ledger.head_height
        if view.hash_at(head) != self.ledger.head_hash:
            raise RuntimeError("merged chain does not extend the ledger's common prefix")
        signers = quorum_signers(comp, lambda m: m not in self.adversary)
        for h in range(head + 1, view.height):
            b = self.certifier.order(view.block_at(h), signers)
            cp = None
            if h in view.checkpoints:
                bh, sd, snap = view.checkpoints[h]
                cp = self.certifier.checkpoint(h, bh, sd, signers)
                self._stable = (h, bh, snap)
            self.ledger.append(b, cp)
        self.contract = copy.deepcopy(view.contract)
        return view.height - (head + 1)

    def verify(self):
        return self.ledger.verify()

    def chain_view(self, upto: int | None = None):
        """This ledger as a `sync.ChainView` (for fast sync / partition merge)."""
        g = self.genesis
        view = ChainView(
            Membership(g.record, g.ca_public, g.chain_id),
            self.cfg,
            self.n,
            weighted=self.weighted_feedback,
            changes=self.ledger.changes,
        )
        last = self.ledger.head_height if upto is None else upto
        for b in self.ledger.blocks_from(0):
            if b.height > last:
                break
            view.append(b)
        return view
