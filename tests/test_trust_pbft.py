"""SS-PBFT safety and liveness under Byzantine replicas and network faults."""

from __future__ import annotations

import numpy as np
import pytest

from skyfleet.trust.blocks import Batch
from skyfleet.trust.driver import Colluder, DoubleVoter, Handler, ShardRun, Silent
from skyfleet.trust.identity import Consortium
from skyfleet.trust.network import Faults, SimNetwork, constant_link
from skyfleet.trust.pbft import PbftInstance
from skyfleet.trust.safety import check_agreement

CONS = Consortium.deterministic_for_tests(10, seed=7)
TIMEOUT = 0.05


def _batch(inst, n, tag: int) -> Batch:
    return Batch(inst[0], inst[1], n, 1000 * tag, ())


def _instance(node, inst, members, tag=0):
    return PbftInstance(
        CONS.identities[node],
        inst,
        members,
        CONS.membership(),
        _batch(inst, len(members), tag),
        view_timeout_s=TIMEOUT,
    )


def run_shard(n=4, *, byz=None, twins=False, faults=None, seed=0, t_end=5.0, rounds=1):
    """Run `rounds` instances on shard 0..n-1; returns (decisions, runs)."""
    byz = byz or {}
    decisions, runs = [], []
    rng = np.random.default_rng(seed)
    members = tuple(range(n))
    for r in range(rounds):
        inst = (r, 0)
        net = SimNetwork(constant_link(10e6, 1e-3), rng, faults=faults or Faults())
        handlers = {}
        for m in members:
            kind = byz.get(m)
            if kind is None:
                handlers[m] = [Handler(_instance(m, inst, members))]
            elif kind == "silent":
                handlers[m] = [Silent(_instance(m, inst, members))]
            elif kind == "double":
                handlers[m] = [DoubleVoter(_instance(m, inst, members))]
            elif kind == "collude":
                handlers[m] = [Colluder(_instance(m, inst, members))]
            elif kind == "twins":
                # each twin talks to half of the honest replicas and to every Byzantine one
                bad = [x for x in byz if x != m]
                honest = [x for x in members if x not in byz]
                half = len(honest) // 2
                a = Colluder(_instance(m, inst, members, tag=1), allowed=honest[:half] + bad)
                b = Colluder(_instance(m, inst, members, tag=2), allowed=honest[half:] + bad)
                handlers[m] = [a, b]
        run = ShardRun(net, handlers)
        run.start(0.0)
        run.run(t_end)
        runs.append(run)
        decisions += [(h.node_id, inst, h.decided.batch.digest) for h in run.honest() if h.decided]
    return decisions, runs


def _all_decided(runs, honest_count):
    for run in runs:
        assert sum(h.decided is not None for h in run.honest()) == honest_count


def test_normal_case_all_commit_same_batch():
    dec, runs = run_shard(4, rounds=3)
    assert not check_agreement(dec)
    _all_decided(runs, 4)
    assert all(h.pbft.view == 0 for h in runs[0].honest())


def test_silent_primary_view_change_then_commit():
    dec, runs = run_shard(4, byz={0: "silent"})
    assert not check_agreement(dec)
    _all_decided(runs, 3)
    assert all(h.decided.view >= 1 for h in runs[0].honest())


def test_slow_primary_triggers_view_change():
    dec, runs = run_shard(4, faults=Faults(slow={0: 1.0}))
    assert not check_agreement(dec)
    _all_decided(runs, 4)
    assert any(h.pbft.stats.view_changes > 0 for h in runs[0].honest())


def test_twins_equivocating_primary_is_safe_and_live():
    # 7 replicas, f = 2: the primary is a Twins pair (one key, two proposals) and one
    # backup double-votes: 2 Byzantine ≤ f.
    dec, runs = run_shard(7, byz={0: "twins", 3: "double"}, seed=3)
    assert not check_agreement(dec)
    _all_decided(runs, 5)
    assert any(
        h.pbft.stats.equivocations_seen or h.pbft.stats.view_changes for h in runs[0].honest()
    )


@pytest.mark.parametrize("seed", range(6))
def test_faulty_network_safe_and_live(seed):
    faults = Faults(drop=0.1, dup=0.2, jitter_s=0.02)
    dec, runs = run_shard(
        4, byz={seed % 4: "double"}, faults=faults, seed=seed, rounds=2, t_end=30.0
    )
    assert not check_agreement(dec)
    _all_decided(runs, 3)


def test_negative_control_f_plus_one_byzantine_is_flagged():
    # n = 4, f = 1, but 2 Byzantine: a Twins primary and a colluding backup vote for both
    # proposals; each honest half then sees a quorum of 3 and the checker must flag it.
    found = False
    for seed in range(5):
        dec, _ = run_shard(4, byz={0: "twins", 1: "collude"}, seed=seed)
        if check_agreement(dec):
            found = True
            break
    assert found


def test_outsider_votes_are_rejected_and_counted():
    outsider = Consortium.deterministic_for_tests(1, seed=99).identities[0]
    members = (0, 1, 2, 3)
    inst = (0, 0)
    p = _instance(1, inst, members)
    from skyfleet.trust.blocks import vote_bytes
    from skyfleet.trust.pbft import Vote

    d = p.proposal.digest
    forged = Vote(b"P", inst, 0, d, 0, outsider.sign(vote_bytes(b"P", 0, 0, 0, d)))
    assert p.on_message(forged, 0.0) == []
    assert p.stats.rejected_msgs == 1 and p.membership.rejected == 1


def _fresh_run(n, faults, seed=0):
    members = tuple(range(n))
    inst = (0, 0)
    net = SimNetwork(constant_link(10e6, 1e-3), np.random.default_rng(seed), faults=faults)
    handlers = {m: [Handler(_instance(m, inst, members))] for m in members}
    return net, ShardRun(net, handlers), inst, members


def test_partition_then_heal_commits_once_healed():
    faults = Faults(partition=[{0, 1}, {2, 3}])
    net, run, inst, _ = _fresh_run(4, faults)
    run.start(0.0)
    run.run(1.0)
    assert all(h.decided is None for h in run.honest())  # no side has a quorum
    faults.partition = None
    run.run(30.0)
    dec = [(h.node_id, inst, h.decided.batch.digest) for h in run.honest() if h.decided]
    assert len(dec) == 4 and not check_agreement(dec)


def test_crash_and_restart_replica_catches_up():
    faults = Faults(crashed={3})
    net, run, inst, members = _fresh_run(4, faults)
    run.start(0.0)
    run.run(0.5)
    assert all(h.decided is not None for h in run.honest() if h.node_id != 3)
    faults.crashed.clear()
    fresh = Handler(_instance(3, inst, members))  # state lost in the crash
    run.handlers[3] = [fresh]
    run._emit(fresh, 0, fresh.start(net.now), net.now)
    run.run(30.0)
    dec = [(h.node_id, inst, h.decided.batch.digest) for h in run.honest() if h.decided]
    assert len(dec) == 4 and not check_agreement(dec)


BYZ_MIXES = [
    {0: "twins", 3: "double"},
    {0: "twins", 5: "collude"},
    {1: "silent", 0: "twins"},
    {0: "silent", 2: "double"},
]


@pytest.mark.parametrize("seed", range(8))
def test_randomised_f_byzantine_mixes_with_faults_n7(seed):
    faults = Faults(drop=0.05 * (seed % 3), dup=0.1, jitter_s=0.03 * (seed % 2))
    dec, runs = run_shard(7, byz=BYZ_MIXES[seed % 4], faults=faults, seed=seed, t_end=60.0)
    assert not check_agreement(dec)
    _all_decided(runs, 5)


def test_a_broadcast_is_serialised_on_the_sender_radio_as_worked_by_hand():
    # 1000 bytes at 8 Mb/s: 1 ms of airtime per copy, 2 ms of propagation, 0.2 W
    net = SimNetwork(constant_link(8e6, 2e-3, 0.0, 0.2), np.random.default_rng(0))
    latest = net.send_many(0, (1, 2, 3), "m", 0.5, 1000)
    # one radio: the copies leave at 0.501, 0.502 and 0.503 s and arrive 2 ms later
    arrivals = sorted((at, node) for at, _, _, node, _ in net._q)
    assert [n for _, n in arrivals] == [1, 2, 3]
    assert [at for at, _ in arrivals] == pytest.approx([0.503, 0.504, 0.505])
    assert latest == pytest.approx(0.505)
    assert net.busy_until[0] == pytest.approx(0.503)
    a = net.acct
    assert (a.msgs, a.attempts, a.bytes, a.by_kind["str"]) == (3, 3, 3000, 3)
    assert a.energy_j[0] == pytest.approx(3 * 0.2 * 1e-3)


@pytest.mark.parametrize("crashed", [set(), {0}])
def test_a_broadcast_is_that_many_unicasts_under_faults(crashed):
    """Outage retransmissions, loss, duplication, jitter, a partition and a crashed sender:
    one `send_many` makes the same draws, times, queue and accounting as one `send` per
    destination."""

    def net():
        faults = Faults(
            drop=0.2, dup=0.3, jitter_s=1e-3, partition=[{0, 1, 2}, {3, 4}], crashed=crashed
        )
        return SimNetwork(constant_link(2e6, 1e-3, 0.4), np.random.default_rng(3), faults=faults)

    many, one = net(), net()
    for k, now in enumerate((0.0, 0.001, 0.05)):
        dsts = (1, 2, 3, 4, 2)[k:]
        many.send_many(0, dsts, "v", now, 300 + k)
        for d in dsts:
            one.send(0, d, "v", now, 300 + k)
    assert many._q == one._q and many.busy_until == one.busy_until
    assert many.acct == one.acct
    assert many.rng.random() == one.rng.random()
    assert one.acct.msgs == 12 and (one.acct.attempts > 12 or crashed)
