"""TrustLayer's automatic partition mode: components beyond A2A range run their own
consensus on side chains, which are merged (reputation-weighted) and written to the ledger
when the swarm reconnects; reconnected nodes fast-sync from their latest stable checkpoint."""

from __future__ import annotations

import numpy as np
from trust_helpers import offload

from skyfleet.config import CommsConfig, TrustConfig
from skyfleet.trust.chain import DETERMINISTIC_KEYS, TrustLayer, channel_link_fn
from skyfleet.trust.contract import ReputationContract
from skyfleet.trust.network import constant_link
from skyfleet.trust.safety import check_agreement
from skyfleet.trust.sharding import components
from skyfleet.trust.tx import decode_tx

CFG = TrustConfig()
RANGE = CommsConfig().a2a_range_m
N = 8
TOGETHER, SPLIT, AFTER = 12, 8, 3  # block intervals


def _fixed_link():
    def make(pos, rng):
        n = pos.shape[0]
        return constant_link(2e6, 1e-4, 0.0, 0.1), np.full((n, n), 1.0)

    return make


def _pos(groups, apart):
    """Each group in a 400 m cluster; the clusters 5 km apart when `apart`, else together."""
    pos = np.zeros((N, 3))
    for g, members in enumerate(groups):
        for k, j in enumerate(members):
            pos[j] = (5000.0 * g * apart + 100.0 * k, 50.0 * g, 80.0)
    return pos


def _run(groups, *, range_m=RANGE, seed=9, split=SPLIT, keys=DETERMINISTIC_KEYS):
    layer = TrustLayer(N, CFG, seed=seed, link_fn=_fixed_link(), range_m=range_m, keys=keys)
    reports, task = [], 0
    layer.heads = []  # type: ignore[attr-defined]
    for r in range(TOGETHER + split + AFTER):
        apart = TOGETHER <= r < TOGETHER + split
        for members in groups:  # offloads inside each group (node 7 of group B always fails)
            m = len(members)
            req, prov = members[r % m], members[(r + 1) % m]
            task += 1
            offload(layer, r, req, prov, task, ok=prov != 7)
        reports.append(layer.step(2.0 * r, _pos(groups, apart)))
        layer.heads.append(layer.ledger.head_height)  # type: ignore[attr-defined]
    return layer, reports


def _ledger_txs(layer):
    return [t for b in layer.ledger.blocks_from(0) for t in b.batch.txs]


def _replayed(layer):
    c = ReputationContract(layer.n, CFG)
    for b in layer.ledger.blocks_from(0):
        c.execute([decode_tx(t) for t in b.batch.txs], b.height)
    return c


def test_components_by_3d_distance():
    pos = np.array([[0, 0, 0], [1000, 0, 0], [2000, 0, 0], [0, 0, 5000], [9000, 0, 0.0]])
    assert components(pos, range(5), 1000.0) == ((0, 1, 2), (3,), (4,))
    assert components(pos, [4, 0, 1], 999.0) == ((0,), (1,), (4,))
    assert channel_link_fn(CommsConfig(), CFG).range_m == RANGE  # type: ignore[attr-defined]


def test_split_sides_commit_independently_then_merge_into_a_verified_ledger():
    layer, reps = _run([(0, 1, 2, 3), (4, 5, 6, 7)])
    head_before = TOGETHER - 1
    split = reps[TOGETHER : TOGETHER + SPLIT]
    # (a) both sides keep committing while split; the ledger keeps the common prefix
    for rep in split:
        assert rep.partitions == ((0, 1, 2, 3), (4, 5, 6, 7))
        assert sorted(rep.block_partition) == [0, 1] and not rep.waiting
        assert rep.txs_committed == 4
    assert all(rep.partitions == (tuple(range(N)),) for rep in reps[:TOGETHER])
    assert layer.heads[TOGETHER - 1 : TOGETHER + SPLIT] == [head_before] * (SPLIT + 1)
    heal = reps[TOGETHER + SPLIT]
    assert heal.merged and heal.healed_blocks == 2 * SPLIT
    assert layer.ledger.head_height == head_before + 2 * SPLIT + AFTER
    # (b) ledger verifies, holds every committed tx exactly once, contract = replay
    assert layer.verify().ok
    committed = [t for rep in reps for b in rep.blocks for t in b.batch.txs]
    ledger_txs = _ledger_txs(layer)
    assert sorted(ledger_txs) == sorted(committed) and len(set(ledger_txs)) == len(ledger_txs)
    assert len(ledger_txs) == 2 * 2 * (TOGETHER + SPLIT + AFTER) and not layer.mempool
    replay = _replayed(layer)
    assert np.array_equal(replay.score, layer.contract.score)
    assert replay.state_digest() == layer.contract.state_digest()
    assert layer.reputation[7] < layer.reputation[[4, 5, 6]].min()
    assert not check_agreement(layer.decisions)
    # fast sync: winners keep their side checkpoint, losers roll back to the common one
    stable_side = head_before + SPLIT  # height 19: a checkpoint inside each side chain
    assert stable_side % CFG.checkpoint_blocks == CFG.checkpoint_blocks - 1
    merged_h = head_before + 1 + 2 * SPLIT
    fetched = set(heal.synced_per_node.values())
    assert fetched == {merged_h - (stable_side + 1), merged_h - CFG.checkpoint_blocks}
    assert heal.synced_blocks == sum(heal.synced_per_node.values()) == 4 * sum(fetched)
    t = layer.totals
    assert (t["partitions"], t["merges"], t["synced_blocks"]) == (1, 1, heal.synced_blocks)
    assert t["blocks"] == TOGETHER + 2 * SPLIT + AFTER


def test_partition_mode_is_deterministic_per_seed():
    def digest(seed):
        layer, reps = _run([(0, 1, 2, 3), (4, 5, 6, 7)], seed=seed)
        return (
            [b.hash for b in layer.ledger.blocks_from(0)],
            [(r.msgs, r.bytes, r.synced_blocks, r.e_bc_j.tolist()) for r in reps],
            layer.contract.state_digest(),
        )

    assert digest(3) == digest(3)


def test_small_side_waits_and_its_txs_commit_after_heal():
    layer, reps = _run([(0, 1, 2, 3, 4), (5, 6, 7)])
    small = {5, 6, 7}
    for rep in reps[TOGETHER : TOGETHER + SPLIT]:
        assert rep.waiting == (5, 6, 7)
        assert rep.block_partition == (0,)
        signers = {decode_tx(t).signer for b in rep.blocks for t in b.batch.txs}
        assert not signers & small
        assert rep.e_bc_j[[5, 6, 7]].sum() == 0.0  # they neither vote nor receive
    assert not layer.mempool and layer.verify().ok
    small_txs = [t for t in _ledger_txs(layer) if decode_tx(t).signer in small]
    assert len(small_txs) == 2 * (TOGETHER + SPLIT + AFTER)
    heal = reps[TOGETHER + SPLIT]
    assert heal.merged and heal.healed_blocks == SPLIT
    # the heal round commits the small side's whole backlog (2 txs per round) with its own
    backlog = [t for b in heal.blocks for t in b.batch.txs if decode_tx(t).signer in small]
    assert len(backlog) == 2 * (SPLIT + 1)
    assert {decode_tx(t).slot for t in backlog} == set(range(TOGETHER, TOGETHER + SPLIT + 1))
    assert set(heal.synced_per_node) == set(range(N))
    replay = _replayed(layer)
    assert replay.state_digest() == layer.contract.state_digest()


def test_no_range_behaves_as_before_and_large_range_never_partitions():
    groups = [(0, 1, 2, 3), (4, 5, 6, 7)]
    base, reps0 = _run(groups, range_m=None)
    assert all(r.partitions == (tuple(range(N)),) and not r.merged for r in reps0)
    assert base.totals["partitions"] == base.totals["merges"] == 0
    assert base.ledger.head_height == TOGETHER + SPLIT + AFTER - 1  # one block per round
    big, reps1 = _run(groups, range_m=1e7)
    assert [b.hash for b in big.ledger.blocks_from(0)] == [
        b.hash for b in base.ledger.blocks_from(0)
    ]
    assert [r.msgs for r in reps1] == [r.msgs for r in reps0]


def test_three_way_split_with_a_channel_link():
    """A2A channel link model, 12 nodes in three groups of four; rejoin pairwise."""
    n = 12
    lf = channel_link_fn(CommsConfig(), CFG)
    layer = TrustLayer(n, CFG, seed=2, link_fn=lf, range_m=lf.range_m)  # type: ignore[attr-defined]
    groups = [(0, 1, 2, 3), (4, 5, 6, 7), (8, 9, 10, 11)]

    def pos(centres):
        p = np.zeros((n, 3))
        for g, members in enumerate(groups):
            for k, j in enumerate(members):
                p[j] = (centres[g] + 60.0 * k, 30.0 * (k % 2), 80.0)
        return p

    plan = [(0, 300, 600)] * 2 + [(0, 5000, 10000)] * 3 + [(0, 300, 10000)] * 2 + [(0, 300, 600)]
    reps = []
    for r, centres in enumerate(plan):
        for members in groups:
            offload(layer, r, members[r % 4], members[(r + 1) % 4], 100 * r + members[0])
        reps.append(layer.step(2.0 * r, pos(centres)))
    assert [len(r.partitions) for r in reps] == [1, 1, 3, 3, 3, 2, 2, 1]
    assert all(sorted(r.block_partition) == [0, 1, 2] for r in reps[2:5])
    assert reps[5].merged and not reps[5].healed_blocks and reps[7].healed_blocks
    assert layer.totals["merges"] == 2 and layer.totals["partitions"] == 1
    assert layer.verify().ok and not layer.mempool
    assert len(_ledger_txs(layer)) == 2 * 3 * len(plan)
    assert _replayed(layer).state_digest() == layer.contract.state_digest()
