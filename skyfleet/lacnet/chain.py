"""What the simulator needs from the trust layer, and the three models of it.

The env talks to a `ChainModel` at four points of a slot: (1) at the offloading decision, the
provider's hash commitment of its continuous parameters (`commit`); (2) per offloaded task, the
latency and energy recording it adds (`task_overhead`); (3) the requester's signed record and
feedback once it learns the outcome (`submit`), which changes reputation only once it takes
effect; (4) the end of the slot (`advance`), when blocks due by then are cut. Admission control
decides whether forged (Sybil) identities are let in.

- `NoChain` — DRL-noBC / w/o blockchain: no overhead, no admission control. Reputation is still
  computed by the same contract, from each record as soon as the requester learns the outcome
  (off chain), so the metrics can score trust-agnostic schemes; the agents do not observe it.
- `ClosedFormChain` — the paper's analytical overhead (Eqs. 15-16); the same contract executes
  at block boundaries (a record in the first block after its release that follows its
  commitment's block). Fast: for training and sweeps.

All three apply the rules of `skyfleet.trust.contract.ReputationContract` to the same records
(the model engines its rating rule on the records' fields, `_ContractFeed`), so the reputation
rules are one set everywhere (see docs/architecture.md).
- `PbftChain` — the real thing: `skyfleet.trust.TrustLayer` with Ed25519 identities, signed
  transactions, SS-PBFT per shard over the simulated A2A network, a SQLite ledger and the
  reputation contract (credibility-weighted feedback, commitment audit). T_BC and E_BC are what
  its messages cost.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from skyfleet.comms import channel
from skyfleet.config import CommsConfig, Scenario, TrustConfig
from skyfleet.lacnet.ratings import Ratings
from skyfleet.trust.audit import (
    SALT_BYTES,
    CommittedParams,
    commitment,
)
from skyfleet.trust.chain import TrustLayer, channel_link_fn
from skyfleet.trust.identity import Identity
from skyfleet.trust.ledger import head_of
from skyfleet.trust.tx import PRICE_SCALE, CommitmentTx, OffloadRecord


@dataclass(frozen=True)
class Offloads:
    """Offloaded tasks of one slot (arrays shaped (J,))."""

    task_id: np.ndarray
    requester: np.ndarray
    """Physical aircraft that offloaded the task."""
    provider: np.ndarray
    """Identity chosen as provider (a Sybil identity when forged ones are admitted)."""
    cycles: np.ndarray
    price: np.ndarray
    """ResourcePrice: one unit per 10⁹ CPU cycles of the task."""
    f_commit_hz: np.ndarray
    """CPU frequency the provider committed to (its allocation in the slot)."""
    p_tx_w: np.ndarray
    env: np.ndarray | int = 0
    """The episode of each offload (a batch of episodes; the model engines only)."""


@dataclass(frozen=True)
class Outcomes:
    """What the requesters learn about offloaded tasks (arrays shaped (J,))."""

    time_s: np.ndarray
    """When the requester learns it (result back, tamper detected, or timeout)."""
    ok: np.ndarray
    """Correct result within T_k^max."""
    deadline_met: np.ndarray
    hash_ok: np.ndarray
    """False for a tampered result (forged hash)."""
    t_compute_s: np.ndarray
    """Service time the provider reports with its result (0 when no result came back)."""


@dataclass
class ChainTick:
    """What `advance` did in one slot."""

    e_bc_j: np.ndarray
    """Chain energy spent by each aircraft in the slot's blocks, J (N,)."""
    blocks: int = 0
    txs: int = 0
    msgs: int = 0
    bytes: int = 0
    view_changes: int = 0
    shards: tuple[tuple[int, ...], ...] = ()
    """The last block interval's shards, members in primary order (real engine only)."""


class ChainModel(Protocol):
    enabled: bool
    admits_sybils: bool

    @property
    def score(self) -> np.ndarray:
        """Fused reputation per identity, (I,)."""
        ...

    @property
    def scores(self) -> np.ndarray:
        """(E, I) fused reputation per identity of each episode (E = 1 but for a batch)."""
        ...

    def commit(self, slot: int, offloads: Offloads) -> None: ...

    def task_overhead(
        self, snr_mean_lin: np.ndarray, p_tx_w: np.ndarray, rate_bps: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(T_BC s, E_BC J) per offloaded task at decision time."""
        ...

    def submit(self, slot: int, offloads: Offloads, outcomes: Outcomes) -> None: ...

    def forge_identities(self, slot: int, attackers: np.ndarray) -> None:
        """Byzantine `attackers` try to act under forged identities this slot."""
        ...

    def advance(
        self, t_end_s: float, pos_enu_m: np.ndarray, speed_mps: np.ndarray
    ) -> ChainTick: ...

    def stats(self, i: int = 0) -> dict: ...


class _ContractFeed:
    """The reputation contract's rating rule fed without consensus, for the model engines.

    The pbft engine signs and orders `CommitmentTx` and `OffloadRecord` and executes
    `trust.contract.ReputationContract` on them. The model engines decide only *when* a record
    executes (`execute_due`), and their records are the contract's happy path by construction:
    every commitment is queued with the decision and executes no later than its record (never
    a record waiting for it), task ids are unique (no duplicate rating), every identity is
    known, a requester never rates itself (its own identities are never its neighbours), and
    each record opens its commitment (the same f_commit, P_tx and salt). So the feed applies
    `ReputationContract._rate` on each record's fields directly — the audit's speed check,
    the credibility weight w = R_requester / max R, and Eqs. 17-19 — without building, hashing
    and re-checking the transactions (`tests/test_lacnet_chain.py` checks it against the
    contract on the same records). The records and tracks are `lacnet.ratings.Ratings` of one
    env, the batched env's mechanism (record by record, compiled).
    """

    def __init__(self, n_identities: int, trust: TrustConfig, num_envs: int = 1) -> None:
        self.ratings = Ratings(num_envs, n_identities, trust)

    def commit(self, slot: int, offloads: Offloads, batch: int) -> None:
        """The commitments of `offloads` for the batch numbered `batch`: each executes before
        its record (see the class docstring), and a commitment alone changes no reputation."""

    def submit(self, slot: int, offloads: Offloads, outcomes: Outcomes, after: int) -> None:
        """Queue the records of `offloads`, each executable at its release time in a batch
        numbered above `after` (the batch that carries its commitment)."""
        self.ratings.push(
            offloads.env,
            outcomes.time_s,
            offloads.requester,
            offloads.provider,
            outcomes.ok & outcomes.deadline_met & outcomes.hash_ok,
            offloads.cycles,
            outcomes.t_compute_s,
            offloads.f_commit_hz,
            after,
        )

    def execute_due(self, t: float, batch: int) -> None:
        """Execute, as batch number `batch`, the records released by `t` whose commitment's
        batch came before this one, in release order."""
        self.ratings.execute_due(t, batch)


def _params(offloads: Offloads, k: int) -> CommittedParams:
    return CommittedParams(float(offloads.f_commit_hz[k]), float(offloads.p_tx_w[k]))


def commitment_tx(slot: int, offloads: Offloads, k: int, salt: bytes) -> CommitmentTx:
    """Offload `k`'s provider commitment (unsigned), as every engine records it."""
    return CommitmentTx(
        slot,
        int(offloads.requester[k]),
        int(offloads.provider[k]),
        int(offloads.task_id[k]),
        int(round(float(offloads.price[k]) * PRICE_SCALE)),
        commitment(_params(offloads, k), salt),
    )


def offload_record(
    slot: int, offloads: Offloads, outcomes: Outcomes, k: int, result_hash: bytes, salt: bytes
) -> OffloadRecord:
    """Offload `k`'s requester record (unsigned) with its outcome and audit opening."""
    return OffloadRecord(
        slot,
        int(offloads.requester[k]),
        int(offloads.provider[k]),
        int(offloads.task_id[k]),
        int(round(float(offloads.price[k]) * PRICE_SCALE)),
        result_hash,
        bool(outcomes.ok[k]),
        bool(outcomes.deadline_met[k]),
        bool(outcomes.hash_ok[k]),
        float(offloads.f_commit_hz[k]),
        float(offloads.p_tx_w[k]),
        salt,
        float(offloads.cycles[k]),
        float(outcomes.t_compute_s[k]),
    )


class NoChain:
    """`num_envs` episodes' off-chain ratings side by side (`Offloads.env` says whose): the
    batched env's E envs; `score` is the first's, `scores` all."""

    enabled = False
    admits_sybils = True

    def __init__(
        self, n_uav: int, n_identities: int, trust: TrustConfig, num_envs: int = 1
    ) -> None:
        self.n_uav = n_uav
        self.num_envs = num_envs
        self._feed = _ContractFeed(n_identities, trust, num_envs)
        self._batch = 0

    @property
    def score(self) -> np.ndarray:
        """Fused reputation per identity of the first episode, (I,)."""
        return self._feed.ratings.score[0]

    @property
    def scores(self) -> np.ndarray:
        """(E, I) fused reputation per identity of every episode."""
        return self._feed.ratings.score

    @property
    def audit_lies(self) -> np.ndarray:
        """(E,) verified commitment lies applied per episode (the contract's `totals.lies`)."""
        return self._feed.ratings.audit_lies

    def commit(self, slot: int, offloads: Offloads) -> None:
        self._feed.commit(slot, offloads, self._batch)

    def task_overhead(self, snr_mean_lin, p_tx_w, rate_bps):
        z = np.zeros(np.shape(rate_bps))
        return z, z

    def submit(self, slot: int, offloads: Offloads, outcomes: Outcomes) -> None:
        # off chain, a record takes effect when the requester learns the outcome
        self._feed.submit(slot, offloads, outcomes, self._batch - 1)

    def forge_identities(self, slot: int, attackers: np.ndarray) -> None:
        pass

    def advance(self, t_end_s, pos_enu_m, speed_mps) -> ChainTick:
        self._feed.execute_due(t_end_s, self._batch)
        return ChainTick(np.zeros(self.n_uav * self.num_envs))

    def stats(self, i: int = 0) -> dict:
        """Episode i's chain figures."""
        return {"audit_lies": int(self.audit_lies[i])}


class ClosedFormChain(NoChain):
    """The paper's closed-form chain overhead; the contract executes at block boundaries: a
    commitment in the first block after the decision, a record in the first block after its
    release that follows its commitment's block."""

    enabled = True
    admits_sybils = False

    def __init__(
        self,
        n_uav: int,
        n_identities: int,
        trust: TrustConfig,
        comms: CommsConfig,
        num_envs: int = 1,
    ):
        super().__init__(n_uav, n_identities, trust, num_envs)
        self.trust = trust
        self.shard_size = 3 * trust.shard_f + 1
        self._snr_th = channel.snr_threshold(trust.r_min_bps, comms.bandwidth_hz)
        self._k_a2a = 10.0 ** (comms.k_a2a_db / 10.0)
        self._blocks = 0
        self._next_block = trust.block_interval_s
        self._batch = 1  # the next block's number

    def submit(self, slot: int, offloads: Offloads, outcomes: Outcomes) -> None:
        self._feed.submit(slot, offloads, outcomes, self._batch)

    def task_overhead(self, snr_mean_lin, p_tx_w, rate_bps):
        """Eq. 16 energy for the shard's consensus messages plus local validation; latency of
        disseminating the transaction to the shard with the expected number of attempts."""
        p_out = np.minimum(
            channel.outage_probability(self._k_a2a, snr_mean_lin, self._snr_th), 0.999
        )
        msg_bits = 8.0 * self.trust.msg_size_bytes
        e_bc = self.trust.e_validation_j + channel.consensus_tx_energy_j(
            self.shard_size, p_tx_w, msg_bits, rate_bps, p_out
        )
        t_bc = 8.0 * self.trust.tx_size_bytes / rate_bps / (1.0 - p_out)
        return t_bc, e_bc

    @property
    def next_block(self) -> int:
        """The number of the next block to be cut: a record submitted now executes in a later
        one (its commitment is in this one)."""
        return self._batch

    @property
    def blocks(self) -> int:
        """Blocks cut so far."""
        return self._blocks

    def cut_blocks(self, t_end_s: float) -> Iterator[tuple[float, int]]:
        """Cut the blocks due by `t_end_s`, in order: yields (the last release time a record
        may have to be in it, its number) before counting it cut. What is sent by τ is in the
        block cut at the next block boundary after τ."""
        bi = self.trust.block_interval_s
        while self._next_block <= t_end_s + 1e-9:
            yield self._next_block - 1e-12, self._batch
            self._batch += 1
            self._next_block += bi
            self._blocks += 1

    def advance(self, t_end_s, pos_enu_m, speed_mps) -> ChainTick:
        before = self._blocks
        for t, batch in self.cut_blocks(t_end_s):
            self._feed.execute_due(t, batch)
        return ChainTick(np.zeros(self.n_uav * self.num_envs), blocks=self._blocks - before)

    def stats(self, i: int = 0) -> dict:
        return {"blocks": self._blocks, "engine": "closed_form", **super().stats(i)}


class _Score:
    """`ReputationTable`-like view of the on-chain scores, padded to the identity count."""

    def __init__(self, chain: PbftChain) -> None:
        self._chain = chain

    @property
    def score(self) -> np.ndarray:
        return self._chain.score


@dataclass(frozen=True)
class _Pending:
    """A requester's record (unsigned until released) waiting for its release time and for the
    block that carries its commitment."""

    after_round: int
    time_s: float
    record: OffloadRecord


class PbftChain:
    """`skyfleet.trust.TrustLayer` behind the env's chain interface."""

    enabled = True
    admits_sybils = False

    def __init__(
        self,
        scenario: Scenario,
        n_identities: int,
        seed: int,
        byzantine: np.ndarray,
        ledger_path: str = ":memory:",
        keys: str | None = None,
    ) -> None:
        self.n_uav = n = scenario.n_uav
        self.n_identities = n_identities
        self.trust = scenario.trust
        self.seed = seed
        self.layer = TrustLayer(
            n,
            scenario.trust,
            seed,
            link_fn=channel_link_fn(scenario.comms, scenario.trust),
            ledger_path=ledger_path,
            keys=keys,
            adversary={int(j): "double" for j in np.flatnonzero(byzantine)},
            range_m=scenario.comms.a2a_range_m,  # beyond it the swarm is partitioned
        )
        self.reputation = _Score(self)
        self._closed = ClosedFormChain(n, n_identities, scenario.trust, scenario.comms)
        self._pending: list[_Pending] = []
        self._next_block = scenario.trust.block_interval_s
        self._t_bc_measured: float | None = None
        self._forged = 0
        self._partitioned_blocks = 0

    @property
    def scores(self) -> np.ndarray:
        """(1, I): the one episode's `score`."""
        return self.score[None]

    @property
    def score(self) -> np.ndarray:
        rep = self.layer.reputation
        out = np.full(self.n_identities, self.trust.r_init)
        k = min(self.n_uav, rep.size)
        out[:k] = rep[:k]
        return out

    def _salt(self, task_id: int) -> bytes:
        return hashlib.sha256(f"salt:{self.seed}:{task_id}".encode()).digest()[:SALT_BYTES]

    def commit(self, slot: int, offloads: Offloads) -> None:
        for k in range(offloads.task_id.size):
            prov = int(offloads.provider[k])
            if prov >= self.n_uav:  # a forged identity cannot sign as a member
                continue
            tid = int(offloads.task_id[k])
            self.layer.sign_and_submit(commitment_tx(slot, offloads, k, self._salt(tid)))

    def task_overhead(self, snr_mean_lin, p_tx_w, rate_bps):
        """Latency: the chain's last measured T_BC (closed form until a block has run); the
        energy is charged per node when the blocks really run (`advance`)."""
        if self._t_bc_measured is None:
            t, _ = self._closed.task_overhead(snr_mean_lin, p_tx_w, rate_bps)
        else:
            t = np.full(np.shape(rate_bps), self._t_bc_measured)
        return t, np.zeros(np.shape(rate_bps))

    def submit(self, slot: int, offloads: Offloads, outcomes: Outcomes) -> None:
        # the record may only be ordered after the block that carries its commitment
        after = self.layer.round
        for k in range(offloads.task_id.size):
            prov = int(offloads.provider[k])
            if prov >= self.n_uav:
                continue
            tid = int(offloads.task_id[k])
            hash_ok = int(bool(outcomes.hash_ok[k]))
            digest = hashlib.sha256(f"result:{self.seed}:{tid}:{hash_ok}".encode()).digest()
            record = offload_record(slot, offloads, outcomes, k, digest, self._salt(tid))
            self._pending.append(_Pending(after, float(outcomes.time_s[k]), record))

    def forge_identities(self, slot: int, attackers: np.ndarray) -> None:
        """Each attacker signs a glowing record for itself under a key the CA never admitted;
        the membership check rejects it (counted in `sybil_rejected`)."""
        for a in attackers.tolist():
            fake_id = self.n_uav + 1000 + int(a)
            key = Identity.from_seed(fake_id, f"sybil:{self.seed}:{a}".encode())
            tid = (1 << 40) + slot * 1000 + int(a)
            tx = OffloadRecord(
                slot,
                fake_id,
                int(a),
                tid,
                0,
                b"\0" * 32,
                True,
                True,
                True,
                1e9,
                0.1,
                self._salt(tid),
                1e9,
                1.0,
            ).signed(key)
            self.layer.submit(tx)
            self._forged += 1

    def advance(self, t_end_s, pos_enu_m, speed_mps) -> ChainTick:
        tick = ChainTick(np.zeros(self.n_uav))
        bi = self.trust.block_interval_s
        while self._next_block <= t_end_s + 1e-9:
            bt = self._next_block
            keep = []
            for p in self._pending:
                if p.time_s <= bt and self.layer.round > p.after_round:
                    self.layer.sign_and_submit(p.record)
                else:
                    keep.append(p)
            self._pending = keep
            rep = self.layer.step(bt, pos_enu_m, speed_mps)
            tick.e_bc_j += rep.e_bc_j[: self.n_uav]
            tick.blocks += len(rep.blocks)
            tick.txs += rep.txs_committed
            tick.msgs += rep.msgs
            tick.bytes += rep.bytes
            tick.view_changes += rep.view_changes
            tick.shards = tuple(tuple(int(m) for m in sh) for sh in rep.shards)
            self._partitioned_blocks += int(len(rep.partitions) > 1)
            if rep.blocks and math.isfinite(rep.t_bc_s):
                self._t_bc_measured = float(rep.t_bc_s)
            self._next_block += bi
        return tick

    def stats(self, i: int = 0) -> dict:
        tot = self.layer.totals
        return {
            "engine": "pbft",
            "blocks": tot["blocks"],
            "txs": tot["txs"],
            "consensus_msgs": tot["msgs"],
            "consensus_bytes": tot["bytes"],
            "view_changes": tot["view_changes"],
            "sybil_attempts": self._forged,
            "rejected": self.layer.membership.rejected,
            "t_bc_s_last": self._t_bc_measured,
            "audit_lies": self.layer.contract.totals.lies,
            "partitions": tot.get("partitions", 0),
            "merges": tot.get("merges", 0),
            "ledger_head": head_of(self.layer.ledger),
        }


def make_chain(
    scenario: Scenario,
    n_identities: int,
    seed: int,
    byzantine: np.ndarray,
    ledger_path: str | None = None,
    keys: str | None = None,
    num_envs: int = 1,
) -> ChainModel:
    """The chain model a scenario asks for (``trust.enabled``, ``trust.engine``), for
    `num_envs` episodes side by side (the model engines; the real engine runs one)."""
    n = scenario.n_uav
    if not scenario.trust.enabled:
        return NoChain(n, n_identities, scenario.trust, num_envs)
    if scenario.trust.engine == "closed_form":
        return ClosedFormChain(n, n_identities, scenario.trust, scenario.comms, num_envs)
    if num_envs != 1:
        raise ValueError(
            "the batched env runs the closed-form chain or none: set trust.engine = "
            f'"closed_form" or trust.enabled = false (scenario {scenario.name!r} has '
            f"trust.engine = {scenario.trust.engine!r})"
        )
    return PbftChain(scenario, n_identities, seed, byzantine, ledger_path or ":memory:", keys)
