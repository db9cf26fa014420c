"""TrustLayer end to end: sharding, real consensus per block interval, contract on committed
txs only, Eq. 16 cross-check of measured energy, fast sync, partition merge."""

from __future__ import annotations

import numpy as np
import pytest
from trust_helpers import offload

from skyfleet.comms.channel import consensus_tx_energy_j
from skyfleet.config import TrustConfig
from skyfleet.trust.chain import DETERMINISTIC_KEYS, TrustLayer
from skyfleet.trust.network import constant_link
from skyfleet.trust.pbft import VOTE_WIRE_BYTES
from skyfleet.trust.safety import check_agreement
from skyfleet.trust.sharding import greedy_shards
from skyfleet.trust.sync import ChainView, merge_partitions

CFG = TrustConfig()


def _pos(n, seed=0):
    rng = np.random.default_rng(seed)
    return np.c_[rng.uniform(0, 2000, (n, 2)), rng.uniform(50, 100, n)]


def _fixed_link(rate=2e6, p_out=0.0, los=1.0):
    def make(pos, rng):
        n = pos.shape[0]
        return constant_link(rate, 1e-4, p_out, 0.1), np.full((n, n), los)

    return make


def test_sharding_respects_3f_plus_1_threshold_and_primary_order():
    rng = np.random.default_rng(4)
    n = 30
    los = rng.uniform(0.5, 1.0, (n, n))
    los = np.minimum(los, los.T)
    np.fill_diagonal(los, 1.0)
    rep = rng.uniform(0, 1, n)
    speed = rng.uniform(0, 25, n)
    sh = greedy_shards(los, rep, speed, f=1, p_th=0.8)
    assert sorted(m for s in sh.shards for m in s) == list(range(n))
    for s in sh.shards:
        assert len(s) >= 4
        key = [(-rep[j], speed[j], j) for j in s]
        assert key == sorted(key)  # members[0] = highest reputation, lowest mobility
        strict = [j for j in s if j not in sh.relaxed]
        for a in strict:
            for b in strict:
                assert a == b or los[a, b] >= 0.8
    with pytest.raises(ValueError):
        greedy_shards(los[:3, :3], rep[:3], speed[:3], f=1, p_th=0.8)


def test_reputation_changes_only_through_committed_blocks_and_ledger_verifies(tmp_path):
    layer = TrustLayer(
        12, CFG, seed=3, ledger_path=str(tmp_path / "run.db"), adversary={5: "silent", 9: "double"}
    )
    pos = _pos(12)
    task = 0
    moved = 0
    for r in range(12):
        before = layer.reputation.copy()
        for req in range(12):
            task += 1
            offload(layer, r, req, (req + 1) % 12, task, ok=(req + 1) % 12 != 5)
        np.testing.assert_array_equal(layer.reputation, before)  # submit alone changes nothing
        rep = layer.step(2.0 * r, pos)
        moved += not np.array_equal(layer.reputation, before)  # a committed block does
        assert rep.blocks and rep.failed_shards == 0
        assert rep.t_bc_s < CFG.block_interval_s
        assert rep.e_bc_j.shape == (12,) and (rep.e_bc_j > 0).all()
    assert moved >= 10  # every block after the first (commitments only) carries records
    assert not check_agreement(layer.decisions)
    assert layer.reputation[5] < layer.reputation[[0, 1, 2, 3]].min()
    assert layer.verify().ok
    assert layer.totals["txs"] == 2 * 12 * 12


def test_measured_consensus_energy_matches_eq16():
    """A backup in a 4-node shard sends per block 2(N_s − 1) votes (PREPARE, COMMIT) and
    N_s − 1 ORDER votes, and every K = 10 blocks N_s − 1 CHECKPOINT votes (the last two of
    VOTE + 8 bytes); with outage p_out and retransmission until delivery, its radio energy
    must match Eq. 16 with N_s → those message counts and sizes."""
    p_out, rate = 0.3, 2e6
    layer = TrustLayer(4, CFG, seed=1, link_fn=_fixed_link(rate, p_out), flat=True)
    e = []
    for r in range(60):
        rep = layer.step(2.0 * r, _pos(4))
        primary = rep.shards[0][0]
        assert rep.view_changes == 0
        e += [rep.e_bc_j[j] for j in rep.shards[0] if j != primary]
    votes = consensus_tx_energy_j(2 * 3, 0.1, 8 * VOTE_WIRE_BYTES, rate, p_out)
    height_votes = consensus_tx_energy_j(
        3 * (1 + 1 / 10), 0.1, 8 * (VOTE_WIRE_BYTES + 8), rate, p_out
    )
    assert np.mean(e) == pytest.approx(float(votes + height_votes), rel=0.05)


@pytest.mark.parametrize("rate", [2e6, 4e6])
def test_measured_t_bc_of_an_empty_block_by_hand(rate):
    """Four nodes, one link of rate R, delay δ = 0.1 ms, no outage; a sender's messages leave one
    after another. Airtimes: PRE-PREPARE a = 8·(109 + 16)/R (vote header + empty batch), vote
    v = 8·109/R. Node 0 (primary) sends the PRE-PREPARE to 1, 2, 3: arrivals a+δ, 2a+δ, 3a+δ;
    each backup then sends PREPARE to the others in id order. Node 1 holds the PRE-PREPARE and
    its own PREPARE and reaches the quorum of 3 with node 2's PREPARE at 2a+2δ+2v (after its own
    sends end at a+δ+3v, since a+δ > v); its COMMITs to 0, 2, 3 leave then, the one to node 3
    arriving at 2a+5v+3δ. Node 3 decides on it (its own COMMIT and node 0's came earlier), last
    of the four: T_BC = 2a + 5v + 3δ."""
    layer = TrustLayer(4, CFG, seed=1, link_fn=_fixed_link(rate, 0.0), flat=True)
    rep = layer.step(0.0, _pos(4))
    a, v, delta = 8 * (VOTE_WIRE_BYTES + 16) / rate, 8 * VOTE_WIRE_BYTES / rate, 1e-4
    assert VOTE_WIRE_BYTES == 109 and rep.blocks[0].batch.wire_bytes() == 16
    assert rep.t_bc_s == pytest.approx(2 * a + 5 * v + 3 * delta, rel=1e-9)


def test_sharded_sends_fewer_messages_than_flat_at_n25():
    pos = _pos(25, 1)
    msgs = {}
    for flat in (False, True):
        layer = TrustLayer(25, CFG, seed=2, flat=flat)
        rep = layer.step(0.0, pos)
        msgs[flat] = rep.msgs / len(rep.blocks)
    assert msgs[True] >= 4 * msgs[False]


def test_fast_sync_fetches_only_blocks_after_the_latest_checkpoint():
    layer = TrustLayer(5, CFG, seed=5, link_fn=_fixed_link())
    for r in range(25):
        offload(layer, r, r % 5, (r + 1) % 5, r)
        layer.step(2.0 * r, _pos(5))
    full = layer.chain_view()
    stale = layer.chain_view(upto=13)  # disconnected after block 13
    assert stale.stable_height == 9
    st = stale.fast_sync(full)
    assert (st.from_height, st.fetched_blocks, st.full_blocks) == (10, 15, 25)
    assert stale.contract.state_digest() == full.contract.state_digest()


def test_partition_sides_commit_independently_and_merge_without_losing_txs():
    def side(nodes, extra_rounds):
        layer = TrustLayer(8, CFG, seed=9, link_fn=_fixed_link(), keys=DETERMINISTIC_KEYS)
        for r in range(12):  # before the partition: everyone together
            offload(layer, r, r % 8, (r + 3) % 8, r)
            layer.step(2.0 * r, _pos(8))
        for r in range(12, 12 + extra_rounds):  # partition: this side only
            a, b = nodes[r % 4], nodes[(r + 1) % 4]
            offload(layer, r, a, b, 1000 * nodes[0] + r)
            layer.step(2.0 * r, _pos(8), nodes=nodes)
        return layer

    a, b = side([0, 1, 2, 3], 6), side([4, 5, 6, 7], 9)
    va, vb = a.chain_view(), b.chain_view()
    assert va.blocks[11].hash == vb.blocks[11].hash and va.blocks[12].hash != vb.blocks[12].hash
    merged, order = merge_partitions(va, [(va.blocks, [0, 1, 2, 3]), (vb.blocks, [4, 5, 6, 7])])
    merged2, _ = merge_partitions(vb, [(vb.blocks, [4, 5, 6, 7]), (va.blocks, [0, 1, 2, 3])])
    assert [x.hash for x in merged.blocks] == [x.hash for x in merged2.blocks]  # deterministic
    txs = {t for blk in va.blocks + vb.blocks for t in blk.batch.txs}
    assert {t for blk in merged.blocks for t in blk.batch.txs} == txs  # nothing lost
    assert len(merged.blocks) == 12 + 6 + 9
    # every node that syncs from the merged chain converges on the same state
    late = ChainView(merged.membership, CFG, 8)
    late.fast_sync(merged)
    assert late.contract.state_digest() == merged.contract.state_digest()


def test_layer_whitewash_and_outsider_tx(tmp_path):
    from skyfleet.trust.identity import Identity
    from skyfleet.trust.tx import CommitmentTx

    layer = TrustLayer(5, CFG, seed=4, link_fn=_fixed_link(), ledger_path=str(tmp_path / "w.db"))
    for r in range(8):
        offload(layer, r, 0, 4, r, ok=False)
        layer.step(2.0 * r, _pos(5))
    sunk = layer.reputation[4]
    new = layer.whitewash(4)
    assert new == 5 and layer.contract.score[5] == pytest.approx(sunk)
    sybil = Identity.from_seed(6, b"z" * 32)
    assert not layer.submit(CommitmentTx(9, 0, 6, 1, 1, bytes(32)).signed(sybil))
    assert layer.membership.rejected >= 1
    offload(layer, 9, 0, 5, 99)  # the new identity works after re-admission
    pos6 = _pos(6)
    rep = layer.step(18.0, pos6)
    assert rep.txs_committed == 2
    assert layer.verify().ok  # history signed by the revoked key still verifies


def test_layer_is_deterministic_per_seed():
    def run(keys):
        layer = TrustLayer(10, CFG, seed=8, keys=keys)
        out, hashes = [], []
        for r in range(3):
            offload(layer, r, r, (r + 2) % 10, r)
            offload(layer, r, (r + 5) % 10, (r + 1) % 10, 100 + r, ok=False)
            rep = layer.step(2.0 * r, _pos(10, r))
            out.append((rep.msgs, rep.bytes, rep.t_bc_s, rep.e_bc_j.tolist(), rep.shards))
            hashes.append([b.hash for b in rep.blocks])
        return out, hashes, layer.reputation.tolist(), layer.genesis.ca_public

    a, b = run(DETERMINISTIC_KEYS), run(DETERMINISTIC_KEYS)
    assert a == b  # test keys: the same seed gives the same chain, byte for byte
    # fresh CSPRNG keys (the default): other keys, other hashes — and the same numbers
    c, d = run(None), run(None)
    assert c[3] != d[3] and c[3] != a[3] and c[1] != d[1]
    assert c[0] == d[0] == a[0] and c[2] == d[2] == a[2]
