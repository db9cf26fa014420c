"""The batched env: in exact mode env e is the single env of seed `seed + e`, bit for bit; in
batched mode its episodes are distributed like the single env's."""

import numpy as np
import pytest

from skyfleet.brain.schemes import make_scheme
from skyfleet.config import load_scenario, replace
from skyfleet.lacnet import kernels
from skyfleet.lacnet.env import LacnetEnv, make_env
from skyfleet.lacnet.vec import VecLacnetEnv, make_vec_env

FREE_RIDERS = ("adversary.selfish_fraction=0.3", "adversary.selfish_cpu_fraction=0.6")
"""Selfish providers that run at 60% of the CPU they commit: on-time results the audit flags."""
VELOCITY = 'flight.trajectory="velocity"'  # the action is the velocity itself: random velocities


CLOSED_FORM = {"trust.enabled": True, "trust.engine": "closed_form"}
"""The closed-form chain: reputation observed and rewarded, no Sybil admitted, T_BC and E_BC
paid, records executed at block boundaries (2 s blocks, 2.5 s slots)."""


def _scenario(name, slots, *extra, chain=False):
    sc = load_scenario(name, [f"sim.slots={slots}", *extra])
    return replace(sc, **(CLOSED_FORM if chain else {"trust.enabled": False}))


def _compare_summaries(single, vec):
    assert vec == single  # the same sums in the same order: one implementation


@pytest.mark.parametrize(
    ("name", "scheme", "extra"),
    [
        ("baseline", "greedy", ()),
        # moving fleets, DoS, Sybils, drops and tampers
        ("high_threat", "random", (VELOCITY,)),
        ("baseline", "random", ("n_uav=6", "flight.d_min_m=400.0", VELOCITY)),  # separation guard
        ("baseline", "random", ()),  # random orbits (the baseline's trajectory)
        ("high_threat", "greedy", FREE_RIDERS),  # commitment lies: the audit's malicious branch
    ],
)
def test_exact_mode_is_e_single_envs_bit_for_bit(name, scheme, extra):
    _exact_mode_against_single_envs(name, scheme, extra)


@pytest.mark.parametrize(
    ("name", "scheme", "extra"),
    [
        ("baseline", "greedy", ()),
        ("high_threat", "random", (VELOCITY,)),  # Sybils refused, DoS aimed by reputation
        ("high_threat", "greedy", FREE_RIDERS),
    ],
)
def test_exact_mode_with_the_closed_form_chain_is_e_single_envs_bit_for_bit(name, scheme, extra):
    _exact_mode_against_single_envs(name, scheme, extra, chain=True)


@pytest.mark.parametrize(
    ("name", "scheme", "extra"),
    [
        ("baseline", "greedy", ()),
        ("high_threat", "random", (VELOCITY,)),
        ("high_threat", "greedy", FREE_RIDERS),
    ],
)
def test_exact_mode_on_the_numpy_paths_is_the_walk_of_single_envs(name, scheme, extra, monkeypatch):
    # the ratings' and draws' numpy paths (as without numba): the ratings in numpy rounds, and
    # each env's draws are Generator calls from Python (the FIFO CPUs are the walk in every
    # mode, inside the compiled serve)
    for kernel in ("fifo_walk", "rate", "draw_poisson", "draw_random", "draw_a2a", "draw_a2g"):
        monkeypatch.setattr(kernels, kernel, None)
    _exact_mode_against_single_envs(name, scheme, extra)


def _exact_mode_against_single_envs(name, scheme, extra, chain=False):
    sc = _scenario(name, 30, *extra, chain=chain)
    e, seed = 3, 11
    singles = [LacnetEnv(sc, seed=seed + i) for i in range(e)]
    schemes = [make_scheme(scheme) for _ in range(e)]
    for i, (env, s) in enumerate(zip(singles, schemes, strict=True)):
        env.reset_arrays(seed + i)
        s.reset(env, seed + i)
    vec = VecLacnetEnv(sc, e, seed=seed)
    vec.reset_arrays(seed)
    held = 0
    for _ in range(sc.sim.slots):
        for i, env in enumerate(singles):
            np.testing.assert_array_equal(vec.observations[i], env.observations)
            np.testing.assert_array_equal(vec.action_mask[i], env.action_mask)
        pairs = zip(schemes, singles, strict=True)
        acts = [s.act(env.observations, env.action_mask) for s, env in pairs]
        target = np.stack([a[0] for a in acts])
        control = np.stack([np.broadcast_to(a[1], (sc.n_uav, 4)) for a in acts])
        rewards = vec.step_arrays(target, control)
        for i, env in enumerate(singles):
            np.testing.assert_array_equal(rewards[i], env.step_arrays(*acts[i]))
            np.testing.assert_array_equal(vec.pos_enu_m[i], env.fleet.pos_enu_m)
            np.testing.assert_array_equal(vec.busy_until[i], env.busy_until)
            np.testing.assert_array_equal(vec.score[i], env.chain.score)
            held += int(env.fleet.held.sum())
        np.testing.assert_array_equal(vec.state()[1], singles[1].state())
    for i, env in enumerate(singles):
        _compare_summaries(env.summary(), vec.summary(i))
    if "flight.d_min_m=400.0" in extra:
        assert held > 0  # the guard held someone: the per-env fallback ran
    if extra == FREE_RIDERS:
        assert vec.audit_lies.min() > 0  # every env rated lies
    if chain:
        # 30 slots of 2.5 s are 75 s: blocks at 2, 4, …, 74 s
        assert vec.blocks == 37 == singles[0].summary()["blocks"]
        assert vec.observations[..., vec.layout.own_index("reputation")].min() > 0


@pytest.mark.parametrize(
    ("names", "chain"), [(("greedy", "local", "random"), False), (("no-agentic",), True)]
)
def test_schemes_act_on_the_whole_batch_as_on_each_env(names, chain):
    sc = _scenario("high_threat", 5, chain=chain)  # no-agentic filters on the reputation
    e = 4
    vec = VecLacnetEnv(sc, e, seed=3)
    vec.reset_arrays(3)
    singles = [LacnetEnv(sc, seed=3 + i) for i in range(e)]
    for name in names:
        batch = make_scheme(name)
        batch.reset(vec, 7)
        ones = [make_scheme(name) for _ in range(e)]
        for i, (s, env) in enumerate(zip(ones, singles, strict=True)):
            env.reset_arrays(3 + i)
            s.reset(env, 7 + i)
        for _ in range(3):
            t, c = batch.act(vec.observations, vec.action_mask)
            assert t.shape == (e, sc.n_uav) and np.shape(c) == (e, sc.n_uav, 4)
            for i, (s, env) in enumerate(zip(ones, singles, strict=True)):
                ti, ci = s.act(env.observations, env.action_mask)
                np.testing.assert_array_equal(t[i], ti)
                np.testing.assert_array_equal(c[i], ci)
            vec.step_arrays(t, c)
            for i, env in enumerate(singles):
                env.step_arrays(t[i], c[i])


def test_bundled_actor_acts_on_the_whole_batch_as_on_each_env():
    sc = _scenario("baseline", 3)
    vec = VecLacnetEnv(sc, 3, seed=0)
    vec.reset_arrays(0)
    batch = make_scheme("skychain")
    batch.reset(vec, 0)
    one = make_scheme("skychain")
    env = LacnetEnv(sc, seed=2)
    env.reset_arrays(2)
    one.reset(env, 2)
    t, c = batch.act(vec.observations, vec.action_mask)
    ti, ci = one.act(env.observations, env.action_mask)
    np.testing.assert_array_equal(t[2], ti)
    np.testing.assert_array_equal(c[2], ci)


def test_pettingzoo_style_step_equals_array_step():
    sc = _scenario("baseline", 4)
    a = make_vec_env(sc, num_envs=2, seed=5)
    b = make_vec_env(sc, num_envs=2, seed=5)
    obs, infos = a.reset(seed=5)
    b.reset_arrays(5)
    assert set(obs) == set(a.possible_agents) and obs["uav_0"].shape == (2, a.layout.dim)
    assert infos["uav_3"]["action_mask"]["target"].shape == (2, a.k + 1)
    s = make_scheme("greedy")
    s.reset(b, 5)
    for _ in range(4):
        t, c = s.act(b.observations, b.action_mask)
        acts = {ag: {"target": t[:, i], "control": c[:, i]} for i, ag in enumerate(a.agents)}
        _, rew, _, truncs, _ = a.step(acts)
        r = b.step_arrays(t, c)
        np.testing.assert_array_equal(np.stack([rew[ag] for ag in a.possible_agents], 1), r)
    assert all(v.all() for v in truncs.values()) and a.agents == []


def test_the_real_chain_is_refused():
    with pytest.raises(ValueError, match='trust.engine = "closed_form"'):
        VecLacnetEnv(load_scenario("baseline"), 2)  # the baseline runs the pbft engine
    env = make_vec_env("baseline", num_envs=2, **CLOSED_FORM)
    assert env.chain_enabled and make_vec_env("baseline", num_envs=2).chain_enabled is False
    with pytest.raises(ValueError, match="rng"):
        make_vec_env("baseline", num_envs=2, rng="fast")


def test_batched_mode_is_distributed_like_single_envs():
    """Per-episode TCR and mean delay of 48 episodes in each mode (same worlds, other draws):
    the means agree within four standard errors of their difference, and the batched mode's
    episodes are not the exact mode's (the draws really differ)."""
    sc = _scenario("high_threat", 40)
    out = {}
    for mode in ("exact", "batched"):
        vec = VecLacnetEnv(sc, 48, seed=100, rng=mode)
        vec.reset_arrays(100)
        s = make_scheme("greedy")
        s.reset(vec, 0)
        for _ in range(sc.sim.slots):
            vec.step_arrays(*s.act(vec.observations, vec.action_mask))
        out[mode] = {k: np.array([m[k] for m in vec.summary()]) for k in ("tcr", "delay_s")}
    for k in ("tcr", "delay_s"):
        a, b = out["exact"][k], out["batched"][k]
        se = np.sqrt(a.var(ddof=1) / a.size + b.var(ddof=1) / b.size)
        assert abs(a.mean() - b.mean()) < 4 * se, (k, a.mean(), b.mean(), se)
        assert not np.array_equal(a, b)


def test_top_level_factory_takes_overrides_like_make_env():
    import skyfleet

    v = skyfleet.make_vec_env("baseline", num_envs=2, seed=4, n_uav=7, sim__slots=3)
    obs = v.reset_arrays(4)
    assert obs.shape == (2, 7, v.layout.dim) and not v.scenario.trust.enabled
    single = skyfleet.make_env("baseline", seed=5, n_uav=7, sim__slots=3, trust__enabled=False)
    single.reset_arrays(5)
    np.testing.assert_array_equal(obs[1], single.observations)


def test_the_batched_env_imports_no_torch_pettingzoo_or_gymnasium():
    import subprocess
    import sys

    code = (
        "import sys, skyfleet.lacnet.vec as v; "
        "bad = {'torch', 'pettingzoo', 'gymnasium'} & set(sys.modules); assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.skipif(kernels.draw_random is None, reason="compiled loops are off")
def test_compiled_draws_are_the_generators_own_draws():
    # each env's draws from its own generator, as E Python calls make them (sizes with zeros,
    # Poisson rates on both sides of numpy's switch to its rejection sampler at 10), and the
    # generators left in the same states
    e = 6
    mine = [np.random.default_rng(i) for i in range(e)]
    ref = [np.random.default_rng(i) for i in range(e)]
    typed = kernels.generators(mine)
    lam = np.random.default_rng(99).uniform(0.0, 30.0, (e, 25))
    counts = np.empty(lam.shape, dtype=np.int64)
    kernels.draw_poisson(typed, lam, counts)
    np.testing.assert_array_equal(
        counts, np.stack([g.poisson(r) for g, r in zip(ref, lam, strict=True)])
    )
    sizes = np.array([0, 3, 7, 0, 9, 2])
    u = np.empty(sizes.sum())
    kernels.draw_random(typed, sizes, u)
    np.testing.assert_array_equal(
        u, np.concatenate([g.random(s) for g, s in zip(ref, sizes, strict=True)])
    )
    ex, ph = np.empty((e, 11)), np.empty((e, 11))
    kernels.draw_a2a(typed, ex, ph)
    for i, g in enumerate(ref):
        np.testing.assert_array_equal(ex[i], g.standard_exponential(11))
        np.testing.assert_array_equal(ph[i], g.random(11))
    uni, ex_l, z_l = np.empty((2, sizes.sum())), np.empty(sizes.sum()), np.empty(sizes.sum())
    kernels.draw_a2g(typed, sizes, uni, ex_l, z_l)
    want = [
        (g.random((2, s)), g.standard_exponential(s), g.standard_normal(s))
        for g, s in zip(ref, sizes, strict=True)
    ]
    np.testing.assert_array_equal(uni, np.concatenate([w[0] for w in want], axis=1))
    np.testing.assert_array_equal(ex_l, np.concatenate([w[1] for w in want]))
    np.testing.assert_array_equal(z_l, np.concatenate([w[2] for w in want]))
    assert [g.bit_generator.state for g in mine] == [g.bit_generator.state for g in ref]


@pytest.mark.parametrize("chain", [False, True])
def test_make_env_of_seed_s_plus_e_is_env_e_of_make_vec_env_over_300_slots(chain):
    # the single env is the batch's E = 1 case of the same phases: env e of an E = 8 batch
    # equals `make_env(seed = s + e)` in everything, the episode's summary included (the same
    # sums in the same order), over 300 slots of moving fleets, DoS, drops and tampers
    over = {"sim.slots": 300, "flight.trajectory": "velocity", **(CLOSED_FORM if chain else {})}
    e, s = 8, 21
    vec = make_vec_env("high_threat", num_envs=e, seed=s, **over)
    vec.reset_arrays(s)
    singles = [
        make_env("high_threat", seed=s + i, **{"trust.enabled": False, **over}) for i in range(e)
    ]
    rngs = [np.random.default_rng(100 + i) for i in range(e)]
    for env in singles:
        env.reset_arrays(env._base_seed)
    k = vec.k
    for _ in range(300):
        target = np.stack([r.integers(0, k + 1, vec.n) for r in rngs])
        lo, hi = vec.control_low, vec.control_high
        control = np.stack(
            [lo[i] + (hi[i] - lo[i]) * r.random((vec.n, 4)) for i, r in enumerate(rngs)]
        )
        rewards = vec.step_arrays(target, control)
        for i, env in enumerate(singles):
            np.testing.assert_array_equal(rewards[i], env.step_arrays(target[i], control[i]))
            np.testing.assert_array_equal(vec.observations[i], env.observations)
            np.testing.assert_array_equal(vec.action_mask[i], env.action_mask)
            np.testing.assert_array_equal(vec.pos_enu_m[i], env.fleet.pos_enu_m)
            np.testing.assert_array_equal(vec.score[i], env.chain.score)
    for i, env in enumerate(singles):
        assert vec.summary(i) == env.summary()
    assert sum(m["dos_fake_jobs"] for m in vec.summary()) > 0
