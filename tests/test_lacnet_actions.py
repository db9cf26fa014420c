"""The env's public options: action modes (hybrid, discrete, continuous), Gymnasium seeding, the
per-slot metrics in infos, team reward, and the state with neighbour slots."""

import numpy as np
import pytest
from gymnasium import spaces
from pettingzoo.test import parallel_api_test

import skyfleet
from skyfleet.lacnet.actions import ACTION_MODES, decode_continuous
from skyfleet.lacnet.controls import ControlDecoding, decode_controls, hold_station
from skyfleet.lacnet.env import STEP_METRICS

SMALL = {"n_uav": 6, "sim.slots": 20}


def _env(actions="hybrid", seed=5, name="train_baseline", **kw):
    return skyfleet.make_env(name, seed=seed, actions=actions, **SMALL, **kw)


@pytest.mark.parametrize("actions", sorted(ACTION_MODES))
def test_every_action_mode_passes_the_parallel_api_test(actions):
    parallel_api_test(_env(actions), num_cycles=25)


def test_spaces_of_each_mode():
    k = _env().k
    assert isinstance(_env("hybrid").action_space("uav_0"), spaces.Dict)
    assert _env("discrete").action_space("uav_2") == spaces.Discrete(k + 1)
    box = _env("continuous").action_space("uav_2")
    assert box == spaces.Box(-1.0, 1.0, (k + 1 + 4,), np.float32)
    with pytest.raises(ValueError, match="actions = 'mixed': expected one of hybrid"):
        _env("mixed")


def test_masks_in_infos_take_each_modes_form():
    _, hy = _env("hybrid").reset(seed=1)
    _, di = _env("discrete").reset(seed=1)
    _, co = _env("continuous").reset(seed=1)
    m = di["uav_0"]["action_mask"]
    assert m.dtype == np.int8 and m.shape == (_env().k + 1,) and m[0] == 1
    np.testing.assert_array_equal(hy["uav_0"]["action_mask"]["target"], m)
    assert hy["uav_0"]["action_mask"]["control"] is None
    assert "action_mask" not in co["uav_0"]
    np.testing.assert_array_equal(co["uav_0"]["target_mask"], m)


def _run(env, act, seed=3, slots=12):
    """Observations and rewards of `slots` dict steps with act(env, obs_dict, infos)."""
    obs, infos = env.reset(seed=seed)
    out = []
    for _ in range(slots):
        obs, rew, _, _, infos = env.step(act(env, obs, infos))
        out.append((np.stack(list(obs.values())), np.array(list(rew.values()))))
    return out


def _same(a, b):
    for (oa, ra), (ob, rb) in zip(a, b, strict=True):
        np.testing.assert_array_equal(oa, ob)
        np.testing.assert_array_equal(ra, rb)


def _masked_choice(env, infos, key):
    """Each agent's highest available slot (an offload wherever one is possible)."""
    return {a: int(np.flatnonzero(infos[a][key])[-1]) for a in env.agents}


def test_discrete_mode_is_the_hybrid_one_holding_station():
    def hybrid(env, obs, infos):
        hold = hold_station(env.control_high)
        pick = {a: int(np.flatnonzero(infos[a]["action_mask"]["target"])[-1]) for a in env.agents}
        return {a: {"target": pick[a], "control": hold[i]} for i, a in enumerate(env.agents)}

    def target_only(env, obs, infos):
        return {a: {"target": act["target"]} for a, act in hybrid(env, obs, infos).items()}

    ref = _run(_env("hybrid"), hybrid)
    _same(ref, _run(_env("discrete"), lambda e, o, i: _masked_choice(e, i, "action_mask")))
    _same(ref, _run(_env("hybrid"), target_only))  # no "control": station held
    # an agent left out computes locally and holds station
    _same(
        _run(_env("hybrid"), lambda e, o, i: {}),
        _run(_env("discrete"), lambda e, o, i: dict.fromkeys(e.agents, 0)),
    )


def test_continuous_mode_decodes_as_the_numpy_actor_does():
    rng = np.random.default_rng(0)
    k1 = _env().k + 1
    draws = [rng.uniform(-1, 1, (6, k1 + 4)) for _ in range(12)]

    to_continuous, to_hybrid = iter(draws), iter(draws)

    def continuous(env, obs, infos):
        a = next(to_continuous)
        return {ag: a[i].astype(np.float32) for i, ag in enumerate(env.agents)}

    def hybrid(env, obs, infos):
        a = next(to_hybrid).astype(np.float32).astype(np.float64)
        o = np.stack([obs[ag] for ag in env.agents])
        mask = np.stack([infos[ag]["action_mask"]["target"] for ag in env.agents])
        target = np.argmax(np.where(mask == 1, a[:, :k1], -np.inf), axis=1)
        control = decode_controls(a[:, k1:], o, ControlDecoding.from_env(env))
        return {ag: {"target": target[i], "control": control[i]} for i, ag in enumerate(env.agents)}

    _same(_run(_env("hybrid"), hybrid), _run(_env("continuous"), continuous))


def test_continuous_target_never_picks_a_masked_slot():
    env = _env("continuous")
    _, infos = env.reset(seed=2)
    mask = np.stack([infos[a]["target_mask"] for a in env.agents])
    assert (mask == 0).any() and (mask[:, 1:] == 1).any()
    act = np.full((env.n, env.k + 5), -1.0)
    act[:, : env.k + 1] = np.where(mask == 1, 0.0, 1.0)  # the masked slots score highest
    best = np.array([np.flatnonzero(m)[-1] for m in mask])
    act[np.arange(env.n), best] = 0.5
    target, _ = decode_continuous(act, env.observations, mask, ControlDecoding.from_env(env))
    np.testing.assert_array_equal(target, best)
    env.step({a: act[i].astype(np.float32) for i, a in enumerate(env.agents)})
    assert env.metrics.invalid_actions == 0


def test_reset_seed_fixes_the_episode_and_the_constructor_seed_the_hardware():
    a, b = _env(seed=7), _env(seed=7)
    oa, _ = a.reset(seed=1)
    ob, _ = b.reset(seed=2)
    np.testing.assert_array_equal(a.cpu_max_hz, b.cpu_max_hz)
    assert not np.array_equal(oa["uav_0"], ob["uav_0"])
    ob, _ = b.reset(seed=1)
    np.testing.assert_array_equal(oa["uav_0"], ob["uav_0"])
    # an unseeded reset continues the stream the last seed started
    na, _ = a.reset()
    nb, _ = b.reset()
    np.testing.assert_array_equal(na["uav_0"], nb["uav_0"])
    assert a.episode_seed == b.episode_seed != 1
    c = _env(seed=8)
    assert not np.array_equal(c.cpu_max_hz, a.cpu_max_hz)
    d = _env(seed=8, hardware_seed=7)
    np.testing.assert_array_equal(d.cpu_max_hz, a.cpu_max_hz)
    od, _ = d.reset(seed=1)
    oa, _ = a.reset(seed=1)
    np.testing.assert_array_equal(od["uav_0"], oa["uav_0"])


def test_step_metrics_in_infos_sum_to_the_episode_summary():
    env = _env("discrete", name="high_threat", **{"trust.engine": "closed_form"})
    _, infos = env.reset(seed=4)
    assert {k: infos["uav_3"][k] for k in STEP_METRICS} == dict.fromkeys(STEP_METRICS, 0.0)
    tot = dict.fromkeys(STEP_METRICS, 0.0)
    while env.agents:
        _, _, _, _, infos = env.step(_masked_choice(env, infos, "action_mask"))
        for k in STEP_METRICS:
            assert infos["uav_0"][k] == infos["uav_5"][k]  # fleet-wide
            tot[k] += infos["uav_0"][k]
    s = env.summary()
    assert tot["tasks"] == s["tasks"] > 0
    assert tot["completed"] == s["completed"]
    assert tot["failed"] == s["tasks"] - s["completed"] > 0
    assert tot["offloaded"] == s["offloaded"] > 0
    assert tot["malicious_offloads"] > 0
    assert tot["malicious_offloads"] / tot["offloaded"] == pytest.approx(s["malicious_share"])
    assert tot["delay_sum_s"] / tot["tasks"] == pytest.approx(s["delay_s"])
    assert tot["energy_j"] / s["slots"] == pytest.approx(s["energy_system_j"])


def test_team_reward_mixes_each_reward_with_the_fleets_mean():
    def act(env, obs, infos):
        return _masked_choice(env, infos, "action_mask")

    own = _run(_env("discrete"), act)
    half = _run(_env("discrete", team_reward=0.5), act)
    for (_, r0), (_, r5) in zip(own, half, strict=True):
        np.testing.assert_allclose(r5, 0.5 * r0 + 0.5 * r0.mean())
    with pytest.raises(ValueError, match=r"team_reward = 1.5: expected a number in \[0, 1\]"):
        _env(team_reward=1.5)


def test_state_with_neighbour_slots():
    plain, wide = _env(), _env(state_neighbours=True)
    obs, _ = plain.reset(seed=3)
    wide.reset(seed=3)
    lay = plain.layout
    st, sw = plain.state(), wide.state()
    assert st.shape == plain.state_space.shape and sw.shape == wide.state_space.shape
    per = st.size // plain.n
    rows = sw.reshape(plain.n, -1)
    np.testing.assert_array_equal(rows[:, :per].ravel(), st)
    np.testing.assert_array_equal(rows[:, per:], np.stack(list(obs.values()))[:, lay.nbr_start :])
    assert rows.shape[1] == per + lay.k * len(lay.nbr_names)


@pytest.mark.parametrize("actions", sorted(ACTION_MODES))
def test_the_batched_env_takes_every_mode_with_an_env_axis(actions):
    e, s, over = 3, 9, {"trust.enabled": False, **SMALL}
    vec = skyfleet.make_vec_env("train_baseline", num_envs=e, seed=s, actions=actions, **over)
    singles = [
        skyfleet.make_env("train_baseline", seed=s + i, actions=actions, **over) for i in range(e)
    ]
    _, vinfos = vec.reset(seed=s)
    infos = [env.reset(seed=s + i)[1] for i, env in enumerate(singles)]
    for _ in range(8):
        per_env = [{a: singles[i].action_space(a).sample() for a in vec.agents} for i in range(e)]
        if actions == "hybrid":
            batch = {
                a: {k: np.stack([p[a][k] for p in per_env]) for k in ("target", "control")}
                for a in vec.agents
            }
        else:
            batch = {a: np.stack([p[a] for p in per_env]) for a in vec.agents}
        _, vrew, _, _, vinfos = vec.step(batch)
        for i, env in enumerate(singles):
            _, rew, _, _, infos[i] = env.step(per_env[i])
            np.testing.assert_array_equal([vrew[a][i] for a in env.agents], list(rew.values()))
            np.testing.assert_array_equal(vec.observations[i], env.observations)
        key = vec.actions.mask_key
        m = vinfos["uav_1"][key]
        m = m["target"] if actions == "hybrid" else m
        np.testing.assert_array_equal(m, vec.action_mask[:, 1])
