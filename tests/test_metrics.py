"""Episode metrics (docs/metrics.md) on a hand-computed two-slot episode."""

from __future__ import annotations

import numpy as np
import pytest

from skyfleet.lacnet.metrics import EpisodeMetrics


def _slot(m, ok, delay, e_task, off, mal, trust, e_uav, e_prop, requester, cycles, cap, offered):
    m.add_slot(
        ok=np.array(ok),
        delay_s=np.array(delay),
        task_energy_j=np.array(e_task),
        offloaded=np.array(off),
        to_malicious=np.array(mal),
        trust=np.array(trust),
        uav_energy_j=np.array(e_uav),
        propulsion_j=np.array(e_prop),
        held=0,
        fake_jobs=0,
        cycles_done=cycles,
        capacity_cycles=cap,
        offered_cycles=offered,
        requester=np.array(requester),
    )


def test_two_slot_episode_by_hand():
    m = EpisodeMetrics(2, 2, reliability=0.95)
    # slot 1: aircraft 0 has two tasks (one offloaded to a malicious node, which fails),
    # aircraft 1 one local task that completes
    _slot(
        m,
        [True, False, True],
        [1.0, 9.0, 2.0],
        [0.5, 1.5, 1.0],
        [False, True, False],
        [False, True, False],
        [0.2],
        [400.0, 420.0],
        [380.0, 390.0],
        [0, 0, 1],
        3e9,
        1e10,
        4e9,
    )
    # slot 2: one offloaded task of aircraft 1, to an honest node of reputation 0.8, completes
    _slot(
        m,
        [True],
        [3.0],
        [2.0],
        [True],
        [False],
        [0.8],
        [410.0, 430.0],
        [385.0, 395.0],
        [1],
        2e9,
        1e10,
        2e9,
    )
    out = m.summary(2.5)
    assert out["tasks"] == 4 and out["completed"] == 3 and out["tcr"] == 0.75
    assert out["delay_s"] == pytest.approx((1 + 9 + 2 + 3) / 4)
    assert out["energy_task_j"] == pytest.approx((0.5 + 1.5 + 1.0 + 2.0) / 4)
    assert out["energy_system_j"] == pytest.approx((820.0 + 840.0) / 2)
    assert out["energy_system_per_uav_j"] == pytest.approx(830.0 / 2)
    assert out["offloaded"] == 2 and out["offload_share"] == 0.5
    assert out["malicious_share"] == 0.5 and out["trust"] == pytest.approx(0.5)
    assert out["propulsion_j_per_slot"] == pytest.approx((770.0 + 780.0) / 2)
    assert out["cpu_utilization"] == pytest.approx(5e9 / 2e10)
    assert out["offered_load"] == pytest.approx(6e9 / 2e10)
    # C5 per requester: aircraft 0 completed 1 of 2, aircraft 1 both of 2
    assert out["c5_reliability"] == 0.95
    assert out["c5_min_requester_tcr"] == 0.5 and out["c5_met_share"] == 0.5


def test_nothing_offloaded_gives_null_trust_and_zero_malicious_share():
    m = EpisodeMetrics(1, 1)
    _slot(m, [True], [1.0], [1.0], [False], [False], [], [1.0], [1.0], [0], 1.0, 1.0, 1.0)
    out = m.summary(1.0)
    assert out["trust"] is None and out["malicious_share"] == 0.0
    assert out["c5_min_requester_tcr"] == 1.0 and out["c5_met_share"] == 1.0
