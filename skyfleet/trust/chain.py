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
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from skyfleet.config import CommsConfig, TrustConfig
from skyfleet.trust.audit import CommittedParams, commitment
from skyfleet.trust.blocks import Batch, Block, Checkpoint, fault_bound, quorum
from skyfleet.trust.contract import ReputationContract
from skyfleet.trust.driver import Colluder, DoubleVoter, Handler, ShardRun, Silent
from skyfleet.trust.identity import Consortium
from skyfleet.trust.ledger import Ledger
from skyfleet.trust.network import Link, LinkModel, SimNetwork
from skyfleet.trust.pbft import VOTE_WIRE_BYTES, Decided, PbftInstance
from skyfleet.trust.sharding import Sharding, greedy_shards
from skyfleet.trust.tx import (
    PRICE_SCALE,
    CommitmentTx,
    OffloadRecord,
    Tx,
    decode_tx,
    tx_hash,
    verify_tx,
)

SPEED_OF_LIGHT_MPS = 299_792_458.0
VIEW_TIMEOUT_S = 0.25
"""First-view PBFT timeout, s (doubles per view). Not a TrustConfig field yet."""

LinkFn = Callable[[np.ndarray, np.random.Generator], tuple[LinkModel, np.ndarray]]
"""(pos_enu_m (N, 3), rng) -> (per-pair link model, (N, N) A2A LoS probability)."""


def channel_link_fn(comms: CommsConfig, trust: TrustConfig, p_tx_w: float | None = None) -> LinkFn:
    """Link model from `skyfleet.comms.channel.A2AChannel`: Shannon rate, Eq. 15 outage
    against R_min, propagation delay d/c, and the ITU-R P.1410 LoS probability."""
    from skyfleet.comms.channel import A2AChannel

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

    return make


class _CheckpointVote:
    """Accounting stand-in for a PBFT CHECKPOINT message (round, height, digest, sig)."""

    inst = None

    @staticmethod
    def wire_bytes() -> int:
        return VOTE_WIRE_BYTES + 8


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

    def __post_init__(self) -> None:
        self.rng = np.random.default_rng(np.random.SeedSequence([self.seed, 0x7255]))
        self.consortium = Consortium.create(self.n, self.seed)
        self.membership = self.consortium.membership()
        self.ledger = Ledger.create(self.ledger_path, self.consortium.record, self.cfg, self.n)
        self.contract = ReputationContract(self.n, self.cfg, weighted=self.weighted_feedback)
        if self.link_fn is None:
            self.link_fn = channel_link_fn(CommsConfig(), self.cfg)
        self.mempool: dict[bytes, Tx] = {}
        self.round = 0
        self.decisions: list[tuple[int, object, bytes]] = []
        self.totals = {"blocks": 0, "txs": 0, "msgs": 0, "bytes": 0, "view_changes": 0}

    # -- transactions ----------------------------------------------------------------------

    @property
    def reputation(self) -> np.ndarray:
        """On-chain fused reputation indexed by node id, (≥ n,) — changed only by committed
        transactions (longer than n once a node has rejoined under a new id)."""
        return self.contract.score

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
        ).signed(self.consortium.identities[provider])
        self.submit(tx)
        return tx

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
        ).signed(self.consortium.identities[requester])
        self.submit(tx)
        return tx

    def whitewash(self, old_id: int) -> int:
        """An insider rejoins under a new identity: old id revoked, the new id starts at
        min(R_init, old reputation) (`ReputationContract.admit_new`)."""
        new_id = max(self.consortium.identities) + 1
        self.consortium.rejoin(old_id, new_id, self.seed)
        self.membership.admit(self.consortium.record)
        self.ledger.add_membership(self.consortium.record)
        self.contract.admit_new(new_id, rejoin_of=old_id)
        return new_id

    # -- one block interval ----------------------------------------------------------------

    def shard(
        self, los_prob: np.ndarray, speed_mps: np.ndarray, nodes: list[int] | None = None
    ) -> Sharding:
        ids = self.consortium.identities if nodes is None else nodes
        alive = np.array(sorted(i for i in ids if i < los_prob.shape[0]))
        if self.flat:
            order = sorted(alive.tolist(), key=lambda j: (-self.reputation[j], speed_mps[j], j))
            return Sharding((tuple(order),), ())
        return greedy_shards(
            los_prob,
            self.reputation,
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
        partition, say); the others neither vote nor receive."""
        pos = np.asarray(pos_enu_m, float)
        speed = np.zeros(pos.shape[0]) if speed_mps is None else np.asarray(speed_mps, float)
        link, los = self.link_fn(pos, self.rng)
        sharding = self.shard(los, speed, nodes)
        shard_of = sharding.shard_of()
        r = self.round
        self.round += 1
        time_ms = int(round(now_s * 1000))
        # transactions go to the shard of their signer, in a canonical order
        per_shard: list[list[bytes]] = [[] for _ in sharding.shards]
        for h in sorted(self.mempool):
            tx = self.mempool[h]
            s = shard_of.get(tx.signer)
            if s is not None:
                per_shard[s].append(tx.to_bytes())
        net = SimNetwork(link, self.rng)
        handlers: dict[int, list[Handler]] = {}
        kinds = {"silent": Silent, "double": DoubleVoter, "collude": Colluder}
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
        run = ShardRun(net, handlers)
        run.start(0.0)
        t_budget = self.cfg.block_interval_s
        run.run(t_budget)
        # decisions: the batch an honest member decided (all honest agree — see safety tests)
        blocks: list[Block] = []
        latencies: list[float] = []
        validated = np.zeros(pos.shape[0])
        t_done = 0.0
        view_changes = sum(h.pbft.stats.view_changes for hs in handlers.values() for h in hs)
        failed = 0
        for s, members in enumerate(sharding.shards):
            honest = [h for m in members for h in handlers[m] if not h.byzantine]
            done = [h for h in honest if h.decided is not None]
            for h in done:
                self.decisions.append((h.node_id, (r, s), h.decided.batch.digest))
            if not done:
                failed += 1
                continue
            dec = done[0].decided
            t_commit = max(h.pbft.decided_at for h in done)
            latencies.append(t_commit)
            validated[list(members)] += len(dec.batch.txs)
            # dissemination: the first f+1 members (≥ 1 honest) send batch + QC to the others
            outsiders = [j for j in shard_of if j not in set(members)]
            t_dis = t_commit
            senders = [h for h in done][: fault_bound(len(members)) + 1]
            for h in senders:
                for j in outsiders:
                    ln = link(h.node_id, j, t_commit)
                    net.send(h.node_id, j, dec, h.pbft.decided_at, dec.wire_bytes())
                    t_dis = max(t_dis, net.busy_until[h.node_id] + ln.delay_s)
            t_done = max(t_done, t_dis)
            blocks.append(self._append(dec, members, handlers, net, t_commit))
        net.clear()
        for h in blocks:
            for raw in h.batch.txs:
                self.mempool.pop(tx_hash(decode_tx(raw)), None)
        e = validated * self.cfg.e_validation_j
        for node, ej in net.acct.energy_j.items():
            if node < e.size:
                e[node] += ej
        acct = net.acct
        n_tx = sum(len(b.batch.txs) for b in blocks)
        self.totals["blocks"] += len(blocks)
        self.totals["txs"] += n_tx
        self.totals["msgs"] += acct.msgs
        self.totals["bytes"] += acct.bytes
        self.totals["view_changes"] += view_changes
        return BlockReport(
            r,
            sharding.shards,
            blocks,
            n_tx,
            acct.msgs,
            acct.attempts,
            acct.bytes,
            t_done if blocks else math.nan,
            latencies,
            e,
            view_changes,
            failed,
            sharding.relaxed,
            self.membership.rejected,
        )

    def _append(self, dec: Decided, members, handlers, net: SimNetwork, t: float) -> Block:
        height = self.ledger.head_height + 1
        block = Block(
            height,
            self.ledger.head_hash,
            dec.batch,
            dec.view,
            members[dec.view % len(members)],
            dec.qc,
        )
        self.contract.execute([decode_tx(raw) for raw in dec.batch.txs], height)
        cp = None
        k = self.cfg.checkpoint_blocks
        if height % k == k - 1:
            honest = [m for m in members if not handlers[m][0].byzantine]
            signers = honest[: quorum(len(members))]
            cp0 = Checkpoint(height, block.hash, self.contract.state_digest(), ())
            sigs = tuple((m, self.consortium.identities[m].sign(cp0.sign_bytes())) for m in signers)
            cp = Checkpoint(height, block.hash, cp0.state_digest, sigs)
            for a in members:  # CHECKPOINT messages inside the shard
                for b in members:
                    if a != b:
                        net.send(a, b, _CheckpointVote(), t, _CheckpointVote.wire_bytes())
        self.ledger.append(block, cp)
        return block

    def verify(self):
        return self.ledger.verify()

    def chain_view(self, upto: int | None = None):
        """This ledger as a `sync.ChainView` (for fast sync / partition merge)."""
        from skyfleet.trust.sync import ChainView

        view = ChainView(self.membership, self.cfg, self.n)
        last = self.ledger.head_height if upto is None else upto
        for b in self.ledger.blocks_from(0):
            if b.height > last:
                break
            view.append(b)
        return view
