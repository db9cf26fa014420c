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

`TrustLayer` holds the wiring and the public API; `step` runs the phases, each in its module:
`plan` (components and shards), `partition` (side chains: split, merge, fast sync, heal),
`rounds` (mempool → proposals, the replicas and their run, the honest decisions), `commit`
(dissemination, each decision placed on the ledger or its side chain), `certify` (the one
quorum-signing path: order certificates, checkpoints and their vote messages) and `report`
(the `BlockReport`, E_BC, the totals); `keys` holds key and identity handling.
"""

from __future__ import annotations

import gc
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import TypeVar

import numpy as np

# trust takes from comms the A2A channel (rate, outage, LoS, distance) that times every message
from skyfleet.comms.channel import SPEED_OF_LIGHT_MPS, A2AChannel
from skyfleet.config import CommsConfig, TrustConfig
from skyfleet.trust.audit import CommittedParams, commitment
from skyfleet.trust.certify import Certifier
from skyfleet.trust.commit import Committer
from skyfleet.trust.contract import ReputationContract
from skyfleet.trust.genesis import make_genesis
from skyfleet.trust.identity import Membership
from skyfleet.trust.keys import (
    DETERMINISTIC_KEYS,
    admit_everywhere,
    genesis_nonce,
    make_consortium,
    rejoin,
)
from skyfleet.trust.ledger import Ledger, VerifyResult
from skyfleet.trust.network import Link, LinkModel, SimNetwork
from skyfleet.trust.partition import Regrouped, SideChains
from skyfleet.trust.plan import ShardPlan, connectivity, plan_shards, shard_nodes
from skyfleet.trust.report import BlockReport, block_report, energy_j, new_totals, tally
from skyfleet.trust.rounds import BlockRound, Replicas, drop_committed, proposals
from skyfleet.trust.sharding import Sharding
from skyfleet.trust.sync import ChainView
from skyfleet.trust.tx import (
    PRICE_SCALE,
    CommitmentTx,
    OffloadRecord,
    Tx,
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


@contextmanager
def cyclic_gc_paused() -> Iterator[None]:
    """Python's cyclic garbage collector held off (then restored as it was) for one block
    interval. An interval allocates some 10^4 short-lived objects (messages, events, votes)
    that reference counting frees; with the collector on they trigger collections that also
    walk the simulator's long-lived objects, which cost about a fifth of the chain's time.
    Reference cycles made meanwhile are collected by the next collection after it."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def channel_link_fn(comms: CommsConfig, trust: TrustConfig, p_tx_w: float | None = None) -> LinkFn:
    """Link model from `skyfleet.comms.channel.A2AChannel`: Shannon rate, Eq. 15 outage
    against R_min, propagation delay d/c, and the ITU-R P.1410 LoS probability. The returned
    function carries `range_m` = `comms.a2a_range_m` (pass it to `TrustLayer(range_m=…)` to
    turn on automatic partition handling)."""
    chan = A2AChannel(comms)
    p = comms.p_tx_max_w if p_tx_w is None else p_tx_w

    def make(pos: np.ndarray, rng: np.random.Generator) -> tuple[LinkModel, np.ndarray]:
        s = chan.sample(pos, rng)
        # Python floats once per interval, so each pair's Link is made without conversions
        rate = chan.rate_bps(s, p).tolist()
        p_out = np.minimum(chan.outage_probability(s, p, trust.r_min_bps), 0.999).tolist()
        delay = (s.dist_m / SPEED_OF_LIGHT_MPS).tolist()
        n = len(rate)
        los = chan.los_probability(pos)
        links: list[list[Link | None]] = [[None] * n for _ in range(n)]  # made once per pair

        def link(src: int, dst: int, now: float) -> Link:
            row = links[src]
            ln = row[dst]
            if ln is None:
                ln = row[dst] = Link(rate[src][dst], delay[src][dst], p_out[src][dst], p)
            return ln

        return link, los

    make.range_m = comms.a2a_range_m  # type: ignore[attr-defined]
    return make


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
        self.totals = new_totals()
        # partition mode: side chains of the components, based at the ledger's checkpoint
        self.sides = SideChains.create(
            self.ledger,
            self.certifier,
            self.membership,
            self.cfg,
            self.n,
            self.weighted_feedback,
            lambda m: m not in self.adversary,
            self.contract,
        )
        self.replicas = Replicas(
            self.consortium, self.membership, self.adversary, self.view_timeout_s
        )
        self.committer = Committer(
            self.ledger, self.certifier, self.cfg, self.sides, self.range_m is not None
        )

    # -- transactions ----------------------------------------------------------------------

    @property
    def reputation(self) -> np.ndarray:
        """On-chain fused reputation indexed by node id, (≥ n,) — changed only by committed
        transactions (longer than n once a node has rejoined under a new id). During a
        partition: the view of the largest component (ties: lowest id)."""
        side = self.sides.reputation()
        return self.contract.score if side is None else side

    @property
    def partitioned(self) -> bool:
        return self.sides.active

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
        # during a partition every side (and its snapshots) admits it
        admit_everywhere([self.contract, *self.sides.contracts()], new_id, old_id)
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
        rep = self.reputation if reputation is None else reputation
        return shard_nodes(
            los_prob, speed_mps, ids, rep, self.cfg, flat=self.flat, max_size=self.max_shard_size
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
        with cyclic_gc_paused():
            return self._step(now_s, pos_enu_m, speed_mps, nodes)

    def _step(
        self, now_s: float, pos_enu_m: np.ndarray, speed_mps: np.ndarray | None, nodes
    ) -> BlockReport:
        pos = np.asarray(pos_enu_m, float)
        speed = np.zeros(pos.shape[0]) if speed_mps is None else np.asarray(speed_mps, float)
        link, los = self._links(pos)
        comps = connectivity(pos, los, self._ids(nodes), self.range_m)
        regrouped = self._regroup(comps)
        plan = self._plan(comps, los, speed)
        rnd = self._consensus(plan.sharding, link, now_s)
        out = self.committer.collect(rnd, plan, self.contract, pos.shape[0], self.decisions)
        rnd.net.clear()
        drop_committed(self.mempool, out.blocks)
        rep = block_report(
            r=rnd.r,
            comps=comps,
            plan=plan,
            out=out,
            regrouped=regrouped,
            acct=rnd.net.acct,
            e_bc_j=energy_j(out.validated, self.cfg.e_validation_j, rnd.net.acct),
            view_changes=rnd.view_changes(),
            rejected=self.membership.rejected,
        )
        tally(self.totals, rep)
        return rep

    # -- the phases of one block interval --------------------------------------------------

    def _links(self, pos: np.ndarray) -> tuple[LinkModel, np.ndarray]:
        """This interval's link model and (N, N) LoS probability at these positions."""
        if self.link_fn is None:
            raise RuntimeError("TrustLayer.link_fn is unset (it is filled in by __post_init__)")
        return self.link_fn(pos, self.rng)

    def _ids(self, nodes: list[int] | None) -> Iterable[int]:
        return self.consortium.identities if nodes is None else nodes

    def _regroup(self, comps: tuple[tuple[int, ...], ...]) -> Regrouped:
        """Side chains for this round's components (`SideChains.regroup`); after a heal the
        layer's contract is the merged chain's."""
        if self.range_m is None:
            return Regrouped()
        g = self.sides.regroup(comps, self.consortium.identities)
        if g.contract is not None:
            self.contract = g.contract
        self.totals["partitions"] += g.splits
        self.totals["merges"] += g.merges
        self.totals["synced_blocks"] += sum(g.synced.values())
        return g

    def _plan(self, comps, los: np.ndarray, speed: np.ndarray) -> ShardPlan:
        """Shard every component of ≥ 3f+1 nodes (smaller ones wait) by its own reputations."""
        min_size = None if self.range_m is None else 3 * self.cfg.shard_f + 1
        return plan_shards(
            comps, los, speed, self.shard, scores=self.sides.scores(), min_size=min_size
        )

    def _consensus(self, sharding: Sharding, link: LinkModel, now_s: float) -> BlockRound:
        """Round `self.round`: its replicas run SS-PBFT per shard over a fresh network."""
        r = self.round
        self.round += 1
        net = SimNetwork(link, self.rng)
        batches = proposals(self.mempool, sharding, r, int(round(now_s * 1000)))
        rnd = BlockRound(r, net, self.replicas.build(r, sharding, batches))
        rnd.run(self.cfg.block_interval_s)
        return rnd

    # -- the ledger ------------------------------------------------------------------------

    def verify(self) -> VerifyResult:
        return self.ledger.verify()

    def chain_view(self, upto: int | None = None) -> ChainView:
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
