"""The accounting of one block interval: the `BlockReport` the simulator takes T_BC and E_BC
from (what was really sent, the measured latencies, per-node energy) and the episode totals
of `TrustLayer.totals`."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from skyfleet.trust.blocks import Block
from skyfleet.trust.commit import Collected
from skyfleet.trust.network import Accounting
from skyfleet.trust.partition import Regrouped
from skyfleet.trust.plan import ShardPlan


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


def new_totals() -> dict[str, int]:
    """The episode totals, all zero."""
    return {
        "blocks": 0,
        "txs": 0,
        "msgs": 0,
        "bytes": 0,
        "view_changes": 0,
        "partitions": 0,
        "merges": 0,
        "synced_blocks": 0,
    }


def energy_j(validated: np.ndarray, e_validation_j: float, acct: Accounting) -> np.ndarray:
    """Per node: validation energy of the transactions it validated + its radio energy."""
    e = validated * e_validation_j
    for node, ej in acct.energy_j.items():
        if node < e.size:
            e[node] += ej
    return e


def block_report(
    *,
    r: int,
    comps: tuple[tuple[int, ...], ...],
    plan: ShardPlan,
    out: Collected,
    regrouped: Regrouped,
    acct: Accounting,
    e_bc_j: np.ndarray,
    view_changes: int,
    rejected: int,
) -> BlockReport:
    """The report of round `r` from what its phases measured."""
    return BlockReport(
        round=r,
        shards=plan.sharding.shards,
        blocks=out.blocks,
        txs_committed=sum(len(b.batch.txs) for b in out.blocks),
        msgs=acct.msgs,
        attempts=acct.attempts,
        bytes=acct.bytes,
        t_bc_s=out.t_done if out.blocks else math.nan,
        commit_latency_s=out.latencies,
        e_bc_j=e_bc_j,
        view_changes=view_changes,
        failed_shards=out.failed,
        relaxed=plan.sharding.relaxed,
        rejected=rejected,
        partitions=comps,
        block_partition=tuple(out.block_comp),
        waiting=plan.waiting,
        merged=regrouped.merged,
        healed_blocks=regrouped.healed,
        synced_blocks=sum(regrouped.synced.values()),
        synced_per_node=regrouped.synced,
    )


def tally(totals: dict[str, int], rep: BlockReport) -> None:
    """Add one interval to the episode totals (partitions, merges and fast-synced blocks are
    counted when the side chains are regrouped)."""
    totals["blocks"] += len(rep.blocks)
    totals["txs"] += rep.txs_committed
    totals["msgs"] += rep.msgs
    totals["bytes"] += rep.bytes
    totals["view_changes"] += rep.view_changes
