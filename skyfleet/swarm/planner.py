"""A node's shard planner (`swarm.consensus`): round r's shard map from committed data only.

The map of round r is `trust.plan.plan_shards` over the chain as it stood after the last block
of round r − `LAG_ROUNDS`: the reputations of the node's own contract and the latest position
report (`trust.tx.PositionTx`) of every node — the launch positions, common to all like the
genesis, for a node that has none on chain yet. Every honest node that holds those blocks
derives the same shards, primaries, first heights and relay trees."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from skyfleet.config import TrustConfig
from skyfleet.swarm.consensus_types import LAG_ROUNDS
from skyfleet.swarm.relay import relay_tree
from skyfleet.trust.entry import LedgerEntry
from skyfleet.trust.plan import plan_shards, shard_nodes
from skyfleet.trust.sharding import Sharding, components
from skyfleet.trust.tx import PositionTx, decode_tx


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


class ShardPlanner:
    """Node `node`'s view of who is in which shard of each round, and where each round's
    blocks go on the chain."""

    def __init__(
        self,
        node: int,
        n: int,
        cfg: TrustConfig,
        score0: np.ndarray,
        launch_pos_enu_m: np.ndarray,
        los_fn: Callable[[np.ndarray], np.ndarray],
        range_m: float,
    ) -> None:
        self.node, self.n, self.cfg = node, n, cfg
        self._los_fn, self._range_m = los_fn, range_m
        launch = (np.asarray(launch_pos_enu_m, float), np.zeros(self.n))
        r0 = np.array(score0, copy=True)
        self.snap: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {
            -r: (r0, *launch) for r in range(1, LAG_ROUNDS + 1)
        }
        """(reputations, positions, speeds) after the last block of each round (rounds
        before 0: the genesis' reputations and the launch positions)."""
        self.reported = (launch[0].copy(), launch[1].copy(), np.full(self.n, -1))
        """The latest committed position report of every node: position, speed, round."""
        self.plans: dict[int, Sharding] = {}
        self.near: dict[int, np.ndarray] = {}
        """Which nodes are in radio range of which, at the positions each round's map used."""
        self.mine: dict[int, int | None] = {}
        """This node's shard in each round planned (None: it waits that round)."""
        self.first: dict[int, int] = {0: 0}
        """Height of each round's first block."""
        self._relays: dict[tuple[int, int], list[int]] = {}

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
        self.near[r] = d <= self._range_m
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

    def relay_children(self, inst: tuple[int, int]) -> list[int]:
        """The nodes this node passes shard `inst`'s decision and block on to
        (`relay.relay_tree` over the range graph of the round's positions)."""
        got = self._relays.get(inst)
        if got is None:
            r, s = inst
            got = relay_tree(self.near[r], self.plans[r].shards[s], self.node)
            self._relays[inst] = got
        return got

    def on_append(self, entry: LedgerEntry, score: np.ndarray) -> None:
        """`entry` is on the ledger, whose reputations are now `score`: note its position
        reports; at a round's last block, keep what the shard map of round r + LAG_ROUNDS
        derives from."""
        b = entry.block.batch
        pos, speed, since = self.reported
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
            self.snap[r] = (np.array(score, copy=True), pos.copy(), speed.copy())
            self.snap.pop(r - 4 * LAG_ROUNDS, None)
            nxt = self.plan(r + 1)
            if nxt is None or nxt.shards:
                break
            r += 1  # a round without shards ends where the one before it did

    def prune(self, placed: list[tuple[int, int]], last_round: int) -> None:
        """Forget the relay trees of the instances `placed` and the range graphs of rounds
        too old for any unplaced block (`last_round`: the newest round placed)."""
        for key in placed:
            self._relays.pop(key, None)
        for r in [r for r in self.near if r < last_round - LAG_ROUNDS]:
            self.near.pop(r)


__all__ = ["ShardPlanner"]
