"""The chain behind the SIL swarm's driver, in one of two forms.

* `AgentChain` — the real SS-PBFT engine (`trust.engine = "pbft"`): every agent runs its own
  replica (`swarm.consensus`) and keeps its own ledger (`swarm.replica`); this object holds
  the consortium's genesis and keys (each node is handed its own), routes each transaction
  to the node that signs it, and gathers what the nodes spent on consensus.
* `ChainService` — no chain, or the closed-form model (Eqs. 15-16), which cuts no blocks:
  the scenario's engine (`lacnet.chain.make_chain`) as one service, fed what the agents
  produce — a provider's `Commit` when it accepts a task becomes its commitment, the
  requester's `Record` when it learns the outcome becomes the record with that outcome —
  and run to each slot's end by `advance`.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable

import numpy as np

from skyfleet.comms.channel import A2AChannel
from skyfleet.lacnet.adversaries import BYZANTINE
from skyfleet.lacnet.chain import (
    SALT_BYTES,
    ChainTick,
    ClosedFormChain,
    Offloads,
    Outcomes,
    commitment_tx,
    make_chain,
    offload_record,
)
from skyfleet.lacnet.world import World
from skyfleet.swarm.agent import Agent
from skyfleet.swarm.consensus import ConsensusNode
from skyfleet.swarm.offload import Commit, Record
from skyfleet.swarm.replica import LedgerReplica
from skyfleet.trust.chain import VIEW_TIMEOUT_S
from skyfleet.trust.genesis import Genesis, make_genesis
from skyfleet.trust.identity import Identity
from skyfleet.trust.keys import genesis_nonce, make_consortium
from skyfleet.trust.tx import CommitmentTx, OffloadRecord


class ChainService:
    def __init__(
        self,
        sc,
        seed: int,
        byzantine: np.ndarray,
        slot_of: Callable[[float], int],
        ledger_path: str | None = None,
        keys: str | None = None,
    ) -> None:
        self.chain = make_chain(sc, sc.n_uav, seed, byzantine, ledger_path, keys)
        self._slot_of = slot_of
        self._bandwidth_hz = sc.comms.bandwidth_hz
        self._ids: dict[tuple[int, int], int] = {}
        self._open: dict[int, tuple[Offloads, int]] = {}

    @property
    def enabled(self) -> bool:
        return self.chain.enabled

    @property
    def score(self) -> np.ndarray:
        return self.chain.score

    def stats(self) -> dict:
        return self.chain.stats()

    def _id(self, requester: int, task: int) -> int:
        """A chain-wide task id for a requester's task."""
        return self._ids.setdefault((requester, task), len(self._ids))

    def commit(self, c: Commit) -> None:
        t = c.task
        gid = self._id(t.requester, t.task)
        offl = _offloads(gid, t.requester, c.provider, t.cycles, c.f_commit_hz, c.p_tx_w)
        slot = self._slot_of(t.slot_start_s)
        self._open[gid] = (offl, slot)
        self.chain.commit(slot, offl)

    def record(self, r: Record, now_s: float) -> None:
        gid = self._id(r.task.requester, r.task.task)
        if gid not in self._open:
            return  # no commitment was made: nothing the contract could check
        offl, slot = self._open.pop(gid)
        self.chain.submit(slot, offl, _outcomes(r, now_s))

    def task_overhead(self, p_tx_w: float, rate_bps: float) -> tuple[float, float]:
        """(T_BC, E_BC) the engine charges one offloaded task, as in the fast path; the rate
        is Shannon's at the link's mean gain, so the mean SNR is 2^(rate/B) − 1."""
        snr = 2.0 ** (rate_bps / self._bandwidth_hz) - 1.0
        t, e = self.chain.task_overhead(np.array([snr]), np.array([p_tx_w]), np.array([rate_bps]))
        return float(t[0]), float(e[0])

    def advance(self, t_end_s: float, pos_enu_m: np.ndarray, speed_mps: np.ndarray) -> ChainTick:
        return self.chain.advance(t_end_s, pos_enu_m, speed_mps)


class AgentChain:
    """The chain as the nodes run it (`swarm.consensus`): the real SS-PBFT engine's
    consortium and genesis, one `ConsensusNode` per agent, and the same interface as
    `ChainService` for the driver — transactions go to the signer's own node, `advance`
    gathers what the nodes spent on consensus since the last call."""

    enabled = True

    def __init__(self, sc, seed: int, slot_of: Callable[[float], int], keys: str | None) -> None:
        self.sc = sc
        self.cfg = sc.trust
        self.seed = seed
        self.consortium = make_consortium(sc.n_uav, seed, keys)
        self.genesis = make_genesis(
            self.consortium, sc.trust, sc.n_uav, genesis_nonce(self.consortium, seed)
        )
        self._slot_of = slot_of
        self.nodes: list = []
        """Each node's `ConsensusNode` (or a stand-in for one in its own process)."""
        self._spent = np.zeros(sc.n_uav)
        self._validated = np.zeros(sc.n_uav)
        self._msgs = self._bytes = self._vc = self._blocks = 0

    def add_nodes(self, nodes: list[ConsensusNode]) -> None:
        self.nodes = nodes

    @property
    def head(self) -> ConsensusNode:
        """The honest node with the longest ledger (lowest id on ties): whose reputations
        the run reports."""
        honest = [x for x in self.nodes if not x.byzantine] or self.nodes
        return max(honest, key=lambda x: (x.replica.height, -x.node))

    @property
    def score(self) -> np.ndarray:
        if not self.nodes:
            return np.full(self.sc.n_uav, self.cfg.r_init)
        return self.head.replica.score

    def commit(self, c: Commit) -> None:
        self.nodes[c.provider].sign(commitment_of(self.seed, c, self._slot_of))

    def record(self, r: Record, now_s: float) -> None:
        self.nodes[r.task.requester].sign(record_of(self.seed, r, now_s, self._slot_of))

    def advance(self, t_end_s: float, pos_enu_m: np.ndarray, speed_mps: np.ndarray) -> ChainTick:
        """What the nodes spent on consensus since the last call: E_comp^BC per transaction
        validated plus P_tx × airtime of every consensus message sent."""
        e = np.zeros(self.sc.n_uav)
        msgs = byts = vc = 0
        for x in self.nodes:
            st = x.stats
            e[x.node] = (
                self.cfg.e_validation_j * (st.validated - self._validated[x.node])
                + st.energy_j
                - self._spent[x.node]
            )
            self._validated[x.node], self._spent[x.node] = st.validated, st.energy_j
            msgs, byts, vc = msgs + st.msgs, byts + st.bytes, vc + st.view_changes
        head = self.head.replica.height if self.nodes else 0
        shards: tuple[tuple[int, ...], ...] = ()
        if self.nodes and self.head.plans:
            shards = self.head.plans[max(self.head.plans)].shards
        tick = ChainTick(
            e,
            blocks=head - self._blocks,
            msgs=msgs - self._msgs,
            bytes=byts - self._bytes,
            view_changes=vc - self._vc,
            shards=shards,
        )
        self._blocks, self._msgs, self._bytes, self._vc = head, msgs, byts, vc
        return tick

    def stats(self) -> dict:
        t_bc = [x.t_bc_s for x in self.nodes if x.t_bc_s is not None]
        st = [x.stats for x in self.nodes]
        return {
            "engine": "pbft",
            "consensus": "agents",
            "blocks": self.head.replica.height if self.nodes else 0,
            "consensus_msgs": sum(x.msgs for x in st),
            "consensus_bytes": sum(x.bytes for x in st),
            "view_changes": sum(x.view_changes for x in st),
            "t_bc_s_last": float(np.mean(t_bc)) if t_bc else None,
            "audit_lies": int(self.head.replica.replay.contract.totals.lies) if self.nodes else 0,
        }


def _gid(requester: int, task: int) -> int:
    """A chain-wide task id: the requester's id and its own task number."""
    return (requester << 32) | task


def _salt(seed: int, gid: int) -> bytes:
    return hashlib.sha256(f"salt:{seed}:{gid}".encode()).digest()[:SALT_BYTES]


def commitment_of(seed: int, c: Commit, slot_of: Callable[[float], int]) -> CommitmentTx:
    """The provider's CommitmentTx (unsigned) for its `Commit`: what its own node signs."""
    t = c.task
    gid = _gid(t.requester, t.task)
    offl = _offloads(gid, t.requester, c.provider, t.cycles, c.f_commit_hz, c.p_tx_w)
    return commitment_tx(slot_of(t.slot_start_s), offl, 0, _salt(seed, gid))


def record_of(seed: int, r: Record, now_s: float, slot_of: Callable[[float], int]) -> OffloadRecord:
    """The requester's OffloadRecord (unsigned) for its `Record`, opening the provider's
    commitment with what the provider's `Accept` said."""
    t = r.task
    gid = _gid(t.requester, t.task)
    offl = _offloads(gid, t.requester, r.provider, t.cycles, r.f_commit_hz, r.p_tx_w)
    digest = hashlib.sha256(f"result:{seed}:{gid}:{int(r.hash_ok)}".encode()).digest()
    return offload_record(
        slot_of(t.slot_start_s), offl, _outcomes(r, now_s), 0, digest, _salt(seed, gid)
    )


def equip(
    agent: Agent,
    sc,
    world: World,
    identity: Identity,
    genesis: Genesis,
    path: str,
    resume: bool = False,
) -> ConsensusNode:
    """Give `agent` its own ledger file at `path` (`resume`: the file it kept before a restart)
    and its own SS-PBFT replica (the real engine); it then observes that ledger's reputations
    and charges its offloads its node's T_BC. Byzantine nodes (the scenario's) vote double and
    forge what they serve."""
    forge = bool(world.adversaries.role[agent.node] == BYZANTINE)
    agent.replica = LedgerReplica(agent.node, genesis, path, forge=forge, resume=resume)
    agent.reputation = lambda r=agent.replica: r.score
    pos = world.pos_enu_m
    p_tx = sc.comms.p_tx_max_w
    dist = np.linalg.norm(pos - pos[agent.node], axis=1)
    agent.consensus = cn = ConsensusNode(
        identity,
        genesis,
        agent.replica,
        pos,
        A2AChannel(sc.comms).los_probability,
        sc.comms.a2a_range_m,
        byzantine=forge,
        view_timeout_s=VIEW_TIMEOUT_S,
        rate_bps=np.array([agent.rate_bps(float(d), p_tx) for d in dist]),
        p_tx_w=p_tx,
    )
    closed = ClosedFormChain(sc.n_uav, sc.n_uav, sc.trust, sc.comms)
    bandwidth = sc.comms.bandwidth_hz

    def overhead(p_tx_w: float, rate_bps: float) -> tuple[float, float]:
        """(T_BC, E_BC) of one offload: the node's last measured T_BC (round start → its own
        shard's block on its ledger, i.e. its transactions of the round committed; the closed
        form before its first), the energy being charged per node as consensus runs
        (`AgentChain.advance`)."""
        if cn.t_bc_s is not None:
            return cn.t_bc_s, 0.0
        snr = 2.0 ** (rate_bps / bandwidth) - 1.0
        t, _ = closed.task_overhead(np.array([snr]), np.array([p_tx_w]), np.array([rate_bps]))
        return float(t[0]), 0.0

    agent.offload.chain_overhead = overhead
    return cn


def _offloads(gid, requester, provider, cycles, f_commit_hz, p_tx_w) -> Offloads:
    return Offloads(
        task_id=np.array([gid]),
        requester=np.array([requester]),
        provider=np.array([provider]),
        cycles=np.array([cycles]),
        price=np.array([cycles / 1e9]),
        f_commit_hz=np.array([f_commit_hz]),
        p_tx_w=np.array([p_tx_w]),
    )


def _outcomes(r: Record, now_s: float) -> Outcomes:
    return Outcomes(
        time_s=np.array([now_s]),
        ok=np.array([r.ok]),
        deadline_met=np.array([r.deadline_met]),
        hash_ok=np.array([r.hash_ok]),
        t_compute_s=np.array([r.t_compute_s]),
    )


__all__ = ["AgentChain", "ChainService", "equip"]
