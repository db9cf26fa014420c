"""The observation as a pure function of a neighbour table: hand-derived vectors, the env's own
table, and a one-aircraft table built from per-neighbour data as a SIL agent would."""

import numpy as np
import pytest

import skyfleet
from skyfleet.brain.schemes import make_scheme
from skyfleet.lacnet.observe import (
    OBS_BOUND,
    Neighbour,
    NeighbourTable,
    ObsLayout,
    Scales,
    batch_summary,
    global_state,
    nearest,
    observe,
    select_neighbours,
    table_for_one,
)

FAST = {"trust.engine": "closed_form"}

S = Scales(
    length_m=1000.0,
    altitude_m=100.0,
    speed_mps=10.0,
    cpu_hz=2.0e9,
    time_s=1.0,
    bits=4.0e6,
    cycles=2.0e9,
    rate_bps=1.0e7,
    range_m=500.0,
    count=4.0,
)
LAY = ObsLayout(k=2)

# aircraft A at (200, 300, 50) m, 5/−2.5 m/s, f^max 1.5 GHz, 0.25 s backlog, f_alloc 1 GHz,
# reputation 0.7, two tasks (3 Mbit, 3 Gcycles, tightest 0.8 s, longest upload 0.1 s); one
# neighbour at (450, 100, 60) m, 5 Mbit/s, 0.5 s backlog, 2 GHz, reputation 0.9, 1.8 GHz.
A_OWN = [0.2, 0.3, 0.5, 0.5, -0.25, 0.75, 0.25, 0.5, 0.7]
A_BATCH = [0.5, 0.75, 1.5, 0.8, 0.1]
A_NBR0 = [1.0, 0.5, -0.4, 0.5, 0.5, 1.0, 0.9, 0.9]
A_NEIGHBOUR = Neighbour((450.0, 100.0, 60.0), 5.0e6, 0.5, 2.0e9, 0.9, 1.8e9)


def _a_batch():
    return batch_summary(
        home=np.zeros(2, dtype=np.int64),
        data_bits=np.array([1.0e6, 2.0e6]),
        cycles=np.array([1.0e9, 2.0e9]),
        deadline_s=np.array([1.2, 0.8]),
        upload_s=np.array([0.1, 0.05]),
        rows=1,
        deadline_max_s=3.0,
    )


def test_layout_has_the_named_features_in_order():
    assert LAY.dim == 9 + 5 + 2 * 8
    assert LAY.own_index("reputation") == 8 and LAY.batch_index("upload") == 13
    np.testing.assert_array_equal(LAY.nbr_index("mask"), [14, 22])


def test_one_aircraft_by_hand():
    table = table_for_one(
        2,
        (200.0, 300.0, 50.0),
        (5.0, -2.5, 0.0),
        1.5e9,
        0.25,
        1.0e9,
        0.7,
        _a_batch(),
        [A_NEIGHBOUR],
    )
    obs, mask = observe(LAY, S, table)
    assert obs.shape == (1, LAY.dim) and obs.dtype == np.float32
    assert mask.dtype == np.int8
    np.testing.assert_array_equal(mask, [[1, 1, 0]])
    expect = np.array(A_OWN + A_BATCH + A_NBR0 + [0.0] * 8, dtype=np.float32)
    np.testing.assert_allclose(obs[0], expect, rtol=1e-6, atol=1e-7)
    assert np.all(obs[0, 22:] == 0.0)  # the empty slot is exactly zero


def test_two_aircraft_by_hand_with_clipping_and_garbage_in_empty_slots():
    """Row 0 is aircraft A (slot 1 empty, holding garbage); row 1 has no tasks, a backlog and a
    speed beyond OBS_BOUND scales, and two neighbours."""
    nan = np.nan
    table = NeighbourTable(
        pos_enu_m=np.array([[200.0, 300.0, 50.0], [0.0, 0.0, 100.0]]),
        vel_enu_mps=np.array([[5.0, -2.5, 0.0], [-1.0e5, 0.0, 0.0]]),
        cpu_max_hz=np.array([1.5e9, 1.0e9]),
        backlog_s=np.array([0.25, 5000.0]),
        f_alloc_hz=np.array([1.0e9, 5.0e8]),
        reputation=np.array([0.7, 0.1]),
        task_count=np.array([2, 0]),
        task_bits=np.array([3.0e6, 0.0]),
        task_cycles=np.array([3.0e9, 0.0]),
        task_min_deadline_s=np.array([0.8, 3.0]),  # row 1: no tasks, so not observed
        task_max_upload_s=np.array([0.1, 0.0]),
        nbr_valid=np.array([[True, False], [True, True]]),
        nbr_pos_enu_m=np.array(
            [[[450.0, 100.0, 60.0], [1e9, 1e9, 1e9]], [[-250.0, 100.0, 0.0], [0.0, 2.0e6, 0.0]]]
        ),
        nbr_rate_bps=np.array([[5.0e6, nan], [2.0e6, 1.0e7]]),
        nbr_backlog_s=np.array([[0.5, 1e9], [0.0, 1.5]]),
        nbr_cpu_max_hz=np.array([[2.0e9, 1e9], [1.0e9, 2.0e9]]),
        nbr_reputation=np.array([[0.9, 5.0], [0.2, 0.0]]),
        nbr_f_alloc_hz=np.array([[1.8e9, 1e9], [4.0e8, 2.0e9]]),
    )
    obs, mask = observe(LAY, S, table)
    np.testing.assert_array_equal(mask, [[1, 1, 0], [1, 1, 1]])
    row1_own = [0.0, 0.0, 1.0, -OBS_BOUND, 0.0, 0.5, OBS_BOUND, 0.25, 0.1]
    row1_batch = [0.0, 0.0, 0.0, 0.0, 0.0]
    row1_nbr = [1.0, -0.5, 0.2, 0.2, 0.0, 0.5, 0.2, 0.2] + [
        1.0,
        0.0,
        OBS_BOUND,
        1.0,
        1.5,
        1.0,
        0.0,
        1.0,
    ]
    expect = np.array(
        [A_OWN + A_BATCH + A_NBR0 + [0.0] * 8, row1_own + row1_batch + row1_nbr], dtype=np.float32
    )
    np.testing.assert_allclose(obs, expect, rtol=1e-6, atol=1e-7)
    assert np.all(obs[0, 22:] == 0.0)
    # the critic's state: own features (reputation given, not observed) and count, cycles
    st = global_state(LAY, S, table, reputation=np.array([0.3, 0.4]))
    a_state = A_OWN[:8] + [0.3] + [0.5, 1.5]
    b_state = row1_own[:8] + [0.4] + [0.0, 0.0]
    np.testing.assert_allclose(st, np.array(a_state + b_state, dtype=np.float32), rtol=1e-6)
    assert st.dtype == np.float32 and st.shape == (2 * 11,)


def test_one_row_table_rejects_more_neighbours_than_slots():
    with pytest.raises(ValueError, match="3 neighbours for 2 slots"):
        table_for_one(2, (0, 0, 0), (0, 0, 0), 1e9, 0.0, 1e9, 0.0, _a_batch(), [A_NEIGHBOUR] * 3)


def test_neighbours_are_the_nearest_admitted_identities_within_range():
    # aircraft 0, 1, 2 and one forged identity (3) of aircraft 2
    dist = np.array([[0.0, 300.0, 100.0], [300.0, 0.0, 900.0], [100.0, 900.0, 0.0]])
    owner = np.array([0, 1, 2, 2])
    own = owner[None, :] == np.arange(3)[:, None]
    admitted = np.array([True, True, True, False])
    nbr = select_neighbours(dist, owner, own, admitted, 500.0, 3)
    np.testing.assert_array_equal(nbr, [[2, 1, -1], [0, -1, -1], [0, -1, -1]])
    # admitted forged identity: after its aircraft's own one (ties keep identity order)
    nbr = select_neighbours(dist, owner, own, np.ones(4, dtype=bool), 500.0, 2)
    np.testing.assert_array_equal(nbr, [[2, 3], [0, -1], [0, -1]])
    # more slots than identities: padded
    assert select_neighbours(dist, owner, own, admitted, 500.0, 6).shape == (3, 6)


def test_nearest_sorts_rows_by_distance_then_index_and_marks_short_rows():
    inf = np.inf
    d = np.array(
        [
            [5.0, 1.0, inf, 1.0, 0.0],  # a tie (1, 3) in index order
            [inf, inf, inf, inf, inf],  # nothing eligible
            [2.0, inf, 3.0, inf, inf],  # fewer than K finite
        ]
    )
    np.testing.assert_array_equal(nearest(d, 3), [[4, 1, 3], [-1, -1, -1], [0, 2, -1]])
    # any leading shape: an (E, N, I) batch is its rows' answer
    np.testing.assert_array_equal(nearest(np.stack([d, d[::-1]]), 2)[1], [[0, 2], [-1, -1], [4, 1]])
    # more slots than entries: padded with -1
    np.testing.assert_array_equal(nearest(d[:, :2], 4)[0], [1, 0, -1, -1])
    # distances a few units in the last place apart are a tie (index order), a relative
    # difference of 1e-12 is not
    a = 1000.0
    close = np.array([[np.nextafter(np.nextafter(a, inf), inf), a, a * (1 - 1e-12)]])
    np.testing.assert_array_equal(nearest(close, 3), [[2, 0, 1]])


def _one_aircraft_table(env, i):
    """What aircraft i of the env would assemble from its own state and its neighbours'
    beacons, one neighbour at a time (no fleet arrays, no `fleet_table`)."""
    owner = env.adv.identity_owner
    t_now = env.slot * env.dt
    backlog = np.maximum(env.busy_until - t_now, 0.0)
    rate_row = env.a2a.rate_bps(env.a2a_sample, np.full(env.n, env.scenario.comms.p_tx_max_w))[i]
    rep = env.chain.score if env.chain.enabled else np.zeros(env.adv.n_identities)
    nbrs = []
    for ident in env.neighbor_ids[i]:
        if ident < 0:
            continue
        j = owner[ident]
        nbrs.append(
            Neighbour(
                tuple(env.fleet.pos_enu_m[j]),
                float(rate_row[j]),
                float(backlog[j]),
                float(env.cpu_max_hz[j]),
                float(rep[ident]),
                float(env.f_alloc[j]),
            )
        )
    mine = env.arrivals.home == i
    b = env.arrivals.tasks
    batch = batch_summary(
        np.zeros(int(mine.sum()), dtype=np.int64),
        b.data_bits[mine],
        b.cycles[mine],
        b.deadline_s[mine],
        env.arrivals.upload_s[mine],
        rows=1,
        deadline_max_s=env.scenario.tasks.deadline_max_s,
    )
    return table_for_one(
        env.k,
        env.fleet.pos_enu_m[i],
        env.fleet.vel_enu_mps[i],
        env.cpu_max_hz[i],
        backlog[i],
        env.f_alloc[i],
        rep[i],
        batch,
        nbrs,
    )


@pytest.mark.parametrize(
    "name, chain",
    [("baseline", True), ("high_threat", False)],  # without the chain, forged identities too
)
def test_env_observations_are_observe_of_its_table_and_of_one_aircraft_tables(name, chain):
    env = skyfleet.make_env(name, seed=2, **FAST, **{"trust.enabled": chain})
    env.reset_arrays(2)
    s = make_scheme("random")
    s.reset(env, 2)
    checked_tasks = 0
    for _ in range(8):
        obs, mask = observe(env.layout, env.scales, env.neighbour_table)
        np.testing.assert_array_equal(obs, env.observations)
        np.testing.assert_array_equal(mask, env.action_mask)
        np.testing.assert_array_equal(
            env.state(),
            global_state(env.layout, env.scales, env.neighbour_table, env.chain.score[: env.n]),
        )
        for i in range(env.n):
            o1, m1 = observe(env.layout, env.scales, _one_aircraft_table(env, i))
            np.testing.assert_array_equal(o1[0], env.observations[i], err_msg=f"aircraft {i}")
            np.testing.assert_array_equal(m1[0], env.action_mask[i])
        checked_tasks += len(env.arrivals.tasks)
        env.step_arrays(*s.act(env.observations, env.action_mask))
    assert checked_tasks > 0 and env.action_mask[:, 1:].any()
    seen_rep = env.observations[:, env.layout.nbr_index("reputation")]
    assert np.any(seen_rep > 0.0) if chain else not seen_rep.any()
    assert chain or (env.neighbor_ids >= env.n).any()


def test_one_aircraft_table_sees_no_reputation_without_the_chain():
    """Without the chain the env observes no reputation; a SIL agent passing zeros agrees."""
    env = skyfleet.make_env("baseline", seed=1, **{"trust.enabled": False})
    env.reset_arrays(1)
    t = env.neighbour_table
    assert not t.reputation.any() and not t.nbr_reputation.any()
    assert np.all(env.observations[:, env.layout.own_index("reputation")] == 0.0)
