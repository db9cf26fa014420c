"""The adversarial schedule checker: ≤ f Byzantine replicas (equivocating twins, replays of
any message from any round or view, forged NEW-VIEWs and decisions, drops, duplicates,
reordering, partitions) never make two honest replicas decide differently; f + 1 do."""

from __future__ import annotations

import pytest

from skyfleet.trust.twins import run_many, run_schedule


def test_500_schedules_with_up_to_f_byzantine_replicas_are_safe():
    out = run_many(500)
    assert out["unsafe"] == 0, out
    # the schedules did decide (safety of a run that never decides would test nothing), and the
    # adversary replayed old messages in them
    assert out["decisions"] > 500 * 4 and out["replays"] > 5000, out


def test_negative_control_f_plus_one_byzantine_replicas_break_agreement():
    out = run_many(100, extra_byzantine=1)
    assert out["unsafe"] >= 1, out
    seed, n = out["first_unsafe"][0]
    res = run_schedule(seed, n, n_byz=(n - 1) // 3 + 1)
    assert res.violations and not res.safe
    v = res.violations[0]
    assert v.value_a != v.value_b and v.node_a != v.node_b


def test_a_schedule_is_a_function_of_its_seed():
    a, b, c = run_schedule(7, 5), run_schedule(7, 5), run_schedule(8, 5)
    assert (a.byzantine, a.decided, a.steps, a.replays) == (
        b.byzantine,
        b.decided,
        b.steps,
        b.replays,
    )
    assert (a.steps, a.replays) != (c.steps, c.replays)


@pytest.mark.slow
def test_20000_schedules_with_up_to_f_byzantine_replicas_are_safe():
    out = run_many(20_000, first_seed=1_000_000)
    assert out["unsafe"] == 0, out
