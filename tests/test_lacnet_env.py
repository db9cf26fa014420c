"""The LACNet env: PettingZoo conformance, determinism, hybrid action space, adversaries."""

import numpy as np
import pytest
from gymnasium import spaces
from pettingzoo.test import parallel_api_test

import skyfleet
from skyfleet.brain.schemes import make_scheme
from skyfleet.config import load_scenario, replace, shipped_scenarios
from skyfleet.lacnet.env import LacnetEnv
from skyfleet.lacnet.tasks import TaskGenerators, device_rates

FAST = {"trust.engine": "closed_form"}
"""Mechanics tests run the closed-form chain (the PBFT chain has its own tests)."""


def _episode(env, scheme="greedy", seed=0, slots=60):
    env.reset_arrays(seed)
    s = make_scheme(scheme)
    s.reset(env, seed)
    for _ in range(slots):
        env.step_arrays(*s.act(env.observations, env.action_mask))
    return env.summary()


@pytest.mark.parametrize("name", shipped_scenarios())
def test_parallel_api(name):
    env = skyfleet.make_env(name, seed=5, **FAST, **{"sim.slots": 25})
    parallel_api_test(env, num_cycles=30)


def test_hybrid_action_space_is_declared():
    env = skyfleet.make_env("baseline", seed=1, **FAST)
    sp = env.action_space("uav_3")
    assert isinstance(sp, spaces.Dict)
    assert sp["target"] == spaces.Discrete(env.k + 1)
    box = sp["control"]
    assert box.shape == (4,)
    assert (
        box.high[0] == 25.0
        and box.low[2] == pytest.approx(0.01)
        and box.high[2] == pytest.approx(0.1)
    )
    assert box.high[3] == pytest.approx(env.cpu_max_hz[3], rel=1e-6)
    assert 1e9 <= env.cpu_max_hz.min() and env.cpu_max_hz.max() <= 2e9
    obs, infos = env.reset(seed=1)
    assert obs["uav_0"].shape == (env.layout.dim,) and obs["uav_0"].dtype == np.float32
    mask = infos["uav_0"]["action_mask"]
    assert set(mask) == {"target", "control"} and mask["control"] is None
    assert mask["target"].shape == (env.k + 1,) and mask["target"].dtype == np.int8
    assert env.state().shape == env.state_space.shape


def test_info_mask_is_what_the_action_space_samples_with():
    """`action_space(a).sample(mask=infos[a]["action_mask"])` (PettingZoo's own sampler) only
    draws targets the mask allows: slot 0 and the occupied neighbour slots."""
    env = skyfleet.make_env("baseline", seed=3, **FAST)
    _, infos = env.reset(seed=3)
    for i, a in enumerate(env.agents):
        m = infos[a]["action_mask"]["target"]
        np.testing.assert_array_equal(m, env.action_mask[i])
        sp = env.action_space(a)
        sp.seed(i)
        drawn = {int(sp.sample(mask=infos[a]["action_mask"])["target"]) for _ in range(200)}
        assert drawn <= set(np.flatnonzero(m).tolist()) and 0 in m.nonzero()[0]


def test_same_seed_same_summary_other_seed_differs():
    a = _episode(skyfleet.make_env("baseline", seed=2, **FAST), seed=11)
    b = _episode(skyfleet.make_env("baseline", seed=2, **FAST), seed=11)
    c = _episode(skyfleet.make_env("baseline", seed=2, **FAST), seed=12)
    a.pop("wall_s", None), b.pop("wall_s", None), c.pop("wall_s", None)
    assert a == b
    assert a != c


def test_dict_step_equals_array_step():
    e1, e2 = (
        skyfleet.make_env("baseline", seed=3, **FAST),
        skyfleet.make_env("baseline", seed=3, **FAST),
    )
    e1.reset(seed=4)
    e2.reset_arrays(4)
    rng = np.random.default_rng(0)
    for _ in range(10):
        target = rng.integers(0, e1.k + 1, e1.n)
        control = rng.uniform(e1.control_low, e1.control_high)
        acts = {a: {"target": target[i], "control": control[i]} for i, a in enumerate(e1.agents)}
        _, rew, _, _, _ = e1.step(acts)
        r2 = e2.step_arrays(target, control)
        np.testing.assert_allclose([rew[a] for a in e1.possible_agents], r2, rtol=1e-6)
    assert e1.summary() == e2.summary()


def test_masked_target_falls_back_to_local_and_is_counted():
    env = skyfleet.make_env(
        "baseline", seed=0, n_uav=3, **{"trust.shard_f": 0}
    )  # 2 neighbours, K = 6 slots
    env.reset_arrays(0)
    assert env.action_mask[:, 3:].sum() == 0
    env.step_arrays(np.full(3, 6), np.column_stack([np.zeros((3, 2)), env.control_high[:, 2:]]))
    assert env.metrics.invalid_actions == 3
    assert env.metrics.offloaded == 0


def test_observation_decodes_to_physical_values():
    env = skyfleet.make_env("baseline", seed=0, **FAST)
    env.reset_arrays(0)
    lay, s = env.layout, env.scales
    obs = env.observations
    np.testing.assert_allclose(obs[:, 0] * s.length_m, env.fleet.pos_enu_m[:, 0], rtol=1e-5)
    np.testing.assert_allclose(
        obs[:, lay.own_index("cpu_max")] * s.cpu_hz, env.cpu_max_hz, rtol=1e-5
    )
    cnt = np.bincount(env.arrivals.home, minlength=env.n)
    np.testing.assert_allclose(obs[:, lay.batch_index("count")] * s.count, cnt, rtol=1e-6)
    # neighbour slots are the nearest admitted identities, in order of distance
    d = np.linalg.norm(env.fleet.pos_enu_m[:, None, :2] - env.fleet.pos_enu_m[None, :, :2], axis=2)
    nb = env.neighbor_ids[0]
    owners = env.adv.identity_owner[nb[nb >= 0]]
    assert np.all(np.diff(d[0, owners]) >= -1e-9)


def test_sybil_identities_only_without_admission_control():
    sc = load_scenario(
        "baseline", ["n_uav=8", "adversary.byzantine_fraction=0.25", 'trust.engine="closed_form"']
    )
    on = LacnetEnv(sc, seed=0)
    on.reset_arrays(0)
    assert on.adv.n_identities == 8 + 2 * 2
    assert (on.neighbor_ids < 8).all()  # forged identities never offered with the chain
    off = LacnetEnv(replace(sc, **{"trust.enabled": False}), seed=0)
    off.reset_arrays(0)
    assert (off.neighbor_ids >= 8).any()
    # reputation is not observed without the chain
    assert np.all(off.observations[:, off.layout.nbr_index("reputation")] == 0.0)
    assert np.any(on.observations[:, on.layout.nbr_index("reputation")] > 0.0)


def _success_on_malicious(p_drop: float) -> tuple[int, int]:
    """Offload to a malicious neighbour wherever one is offered, for 120 slots: (completed,
    offloaded to a malicious node)."""
    sc = load_scenario(
        "baseline",
        [
            "adversary.p_tamper=0.0",
            f"adversary.p_drop={p_drop}",
            "adversary.dos_tasks_per_slot=0.0",
            'trust.engine="closed_form"',
        ],
    )
    env = LacnetEnv(sc, seed=0)
    env.reset_arrays(0)
    ok_mal = tot_mal = 0
    for _ in range(120):
        mal_slots = np.zeros(env.n, dtype=np.int64)
        for i in range(env.n):
            nb = env.neighbor_ids[i]
            hit = np.flatnonzero(
                (nb >= 0) & env.adv.malicious[env.adv.identity_owner[np.maximum(nb, 0)]]
            )
            mal_slots[i] = hit[0] + 1 if hit.size else 0
        env.step_arrays(mal_slots, np.column_stack([np.zeros((env.n, 2)), env.control_high[:, 2:]]))
        last = env.last
        to_mal = env.adv.malicious[last.offload_to]
        tot_mal += int(to_mal.sum())
        ok_mal += int((last.offload_ok & to_mal).sum())
    return ok_mal, tot_mal


def test_byzantine_providers_drop_about_p_drop():
    """A Byzantine provider drops a task with p_drop = 0.9, so at most 1 − p_drop = 0.1 of the
    tasks sent to it succeed; of those it keeps, at least the share that succeeds when it drops
    nothing (dropping only lightens its queue): 0.1·s₀ ≤ rate ≤ 0.1, within 4σ."""
    ok_mal, tot_mal = _success_on_malicious(0.9)
    ok0, tot0 = _success_on_malicious(0.0)
    assert tot_mal > 300 and tot0 > 300
    lo, hi = 0.1 * ok0 / tot0, 0.1
    rate = ok_mal / tot_mal
    sd = lambda p: np.sqrt(p * (1 - p) / tot_mal)  # noqa: E731 (binomial σ at a bound)
    assert lo - 4 * sd(lo) <= rate <= hi + 4 * sd(hi), (rate, lo)
    assert lo - 4 * sd(lo) > 0  # a provider that drops everything fails the test


def test_task_generators_rates_and_ranges():
    cfg = load_scenario("baseline").tasks
    rng = np.random.default_rng(0)
    rates = device_rates(cfg, rng)
    assert rates.mean() == pytest.approx(0.5)
    assert rates.min() >= 0.5 * 0.2 * 0.8 and rates.max() <= 0.5 * 1.8 * 1.2
    gen = TaskGenerators(cfg, rates, rng)
    counts = np.zeros(cfg.n_devices)
    for _ in range(2000):
        b = gen.emit()
        counts += np.bincount(b.device, minlength=cfg.n_devices)
        assert ((b.data_bits >= 0.5e6) & (b.data_bits <= 2e6)).all()
        assert ((b.density_cpb >= 500) & (b.density_cpb <= 2500)).all()
    np.testing.assert_allclose(counts / 2000, rates, atol=5 * np.sqrt(rates.max() / 2000))


def test_capacity_exceeds_load_in_baseline_but_not_in_high_load():
    for name, more in (("baseline", True), ("high_load", False)):
        env = skyfleet.make_env(name, seed=0, **FAST)
        env.reset_arrays(0)
        capacity_hz = env.cpu_max_hz.sum()
        load_hz = TaskGenerators(env.scenario.tasks, env.dev_rate, None).offered_load_hz(env.dt)
        assert bool(capacity_hz > load_hz) == more, (name, capacity_hz, load_hz)


def test_offloading_matters_in_baseline():
    """The local scheme completes at most 70 % of the tasks (mean of five layouts)."""
    tcr = [
        _episode(skyfleet.make_env("baseline", seed=s, **FAST), "local", seed=s, slots=300)["tcr"]
        for s in range(5)
    ]
    assert np.mean(tcr) <= 0.70, tcr


def test_separation_and_speed_hold_under_random_controls():
    env = skyfleet.make_env("baseline", seed=0, **FAST)
    env.reset_arrays(0)
    rng = np.random.default_rng(1)
    prev = env.fleet.pos_enu_m.copy()
    for _ in range(100):
        env.step_arrays(rng.integers(0, 7, env.n), rng.uniform(env.control_low, env.control_high))
        pos = env.fleet.pos_enu_m
        d = np.linalg.norm(pos[:, None] - pos[None], axis=2) + np.eye(env.n) * 1e9
        assert d.min() >= 50.0 - 1e-6
        assert np.linalg.norm(pos - prev, axis=1).max() <= 25.0 * env.dt + 1e-6
        prev = pos.copy()


def test_reward_is_the_papers_formula_with_its_normalisation():
    env = skyfleet.make_env("baseline", seed=4, **FAST)
    env.reset_arrays(4)
    s = make_scheme("greedy")
    s.reset(env, 4)
    rw = env.scenario.reward
    for _ in range(20):
        r = env.step_arrays(*s.act(env.observations, env.action_mask))
        last = env.last
        expect = -(
            rw.w_d * last.delay_cost_s / rw.delay_ref_s + rw.w_e * last.energy_j / rw.energy_ref_j
        )
        expect += rw.w_r * last.trust_term
        np.testing.assert_allclose(r, expect, rtol=1e-12)
    assert (env.last.trust_term > 0).any()


def test_pbft_chain_energy_is_in_the_reward_as_in_the_metrics():
    """Under the pbft engine each aircraft's measured chain energy is part of its E_i: the
    per-aircraft energies summed over the episode equal the metrics' system energy (which
    counts the chain's blocks), and the reward is the paper's formula on that E_i."""
    env = skyfleet.make_env("baseline", seed=4, **{"trust.engine": "pbft"})
    env.reset_arrays(4)
    s = make_scheme("greedy")
    s.reset(env, 4)
    rw = env.scenario.reward
    total, with_chain = 0.0, 0
    for _ in range(6):
        e_before = env.metrics.bc_energy_sum
        r = env.step_arrays(*s.act(env.observations, env.action_mask))
        last = env.last
        total += float(last.energy_j.sum())
        e_chain = env.metrics.bc_energy_sum - e_before
        with_chain += e_chain > 0
        expect = -(
            rw.w_d * last.delay_cost_s / rw.delay_ref_s + rw.w_e * last.energy_j / rw.energy_ref_j
        )
        np.testing.assert_allclose(r, expect + rw.w_r * last.trust_term, rtol=1e-12)
    assert with_chain >= 2 and env.metrics.bc_energy_sum > 0
    assert total == pytest.approx(env.metrics.system_energy_sum, rel=1e-12)


def test_an_idle_hovering_aircraft_spends_exactly_hover_power():
    # no tasks, no DoS: E_i = P_prop(0) * slot = 168.49 W * 2.5 s
    env = skyfleet.make_env(
        "baseline",
        seed=0,
        **FAST,
        **{"tasks.arrival_rate": 0.0, "adversary.dos_tasks_per_slot": 0.0},
    )
    env.reset_arrays(0)
    env.step_arrays(
        np.zeros(env.n, dtype=np.int64),
        np.column_stack([np.zeros((env.n, 2)), env.control_high[:, 2:]]),
    )
    np.testing.assert_allclose(env.last.energy_j, 168.49 * 2.5, rtol=2e-4)
    np.testing.assert_allclose(env.last.delay_cost_s, 0.0)


def test_no_chain_means_no_trust_term_and_no_overhead():
    env = skyfleet.make_env("baseline", seed=1, **{"trust.enabled": False})
    env.reset_arrays(1)
    s = make_scheme("random")
    s.reset(env, 1)
    for _ in range(10):
        env.step_arrays(*s.act(env.observations, env.action_mask))
        assert not env.last.trust_term.any()
    out = env.summary()
    assert out["chain"] is False and "blocks" not in out
