"""The `gto` and `no-agentic` schemes: what they read from the observation, the slot game's
equilibrium, determinism, and `run --json`'s scheme_stats."""

import json

import numpy as np
import pytest

from skyfleet import make_env
from skyfleet.brain.schemes import make_scheme, scheme_names, scheme_stats
from skyfleet.lacnet.episode import run_episode

CF = {"trust__engine": "closed_form"}


def _env(**kw):
    return make_env("baseline", seed=0, **{"sim__slots": 30, **CF, **kw})


def test_registered_with_their_flags():
    assert {"gto", "no-agentic"} <= set(scheme_names())
    assert make_scheme("gto").uses_chain is False
    assert make_scheme("no-agentic").uses_chain is True
    assert not make_scheme("gto").needs_policy and not make_scheme("no-agentic").needs_policy


def test_gto_matches_neighbour_slots_to_the_aircraft_behind_them():
    env = _env()
    env.reset_arrays(0)
    gto = make_scheme("gto")
    gto.reset(env, 0)
    for _ in range(5):
        prov = gto._providers(env.observations, env.action_mask)
        ids = env.neighbor_ids
        owner = env.adv.identity_owner
        want = np.where(ids >= 0, owner[np.maximum(ids, 0)], -1)
        assert np.array_equal(prov[:, 1:], want)
        assert np.array_equal(prov[:, 0], np.arange(env.n))
        env.step_arrays(*gto.act(env.observations, env.action_mask))


def test_gto_choice_is_a_nash_equilibrium_of_the_slot_game():
    env = _env()
    env.reset_arrays(0)
    gto = make_scheme("gto")
    gto.reset(env, 0)
    checked = 0
    for _ in range(8):
        obs, mask = env.observations, env.action_mask
        games, hits = gto.games, gto.cap_hits
        choice, _ = gto.act(obs, mask)
        if gto.games > games and gto.cap_hits == hits:
            # no player can lower its own cost by moving alone
            g = gto.game(obs, mask)
            load = gto.load_of(g, choice)
            for i in g.players:
                load[g.provider[i, choice[i]]] -= g.cycles[i]
                cost = gto.cost(g, i, load)
                assert np.isfinite(cost[choice[i]])
                assert cost[choice[i]] <= cost.min() * (1 + 1e-9) + 1e-12
                load[g.provider[i, choice[i]]] += g.cycles[i]
            checked += 1
        env.step_arrays(choice, gto._hover)
    assert checked >= 3


def test_gto_is_deterministic_and_counts_its_games():
    a = run_episode(_env(), make_scheme("gto"), 3)
    g = make_scheme("gto")
    b = run_episode(_env(), g, 3)
    a.pop("wall_s"), b.pop("wall_s")
    assert a == b
    st = scheme_stats(g)
    assert st["slots"] == 30 and 0 < st["games"] <= 30
    assert 0 <= st["cap_hits"] <= st["games"] and st["rounds_mean"] >= 1


def test_gto_round_cap_of_one_is_counted():
    g = make_scheme("gto", max_rounds=1)
    run_episode(_env(), g, 0)
    st = g.stats()
    # one round from "all local" rarely settles: most games end at the cap
    assert st["cap_hits"] > 0 and st["rounds_mean"] == 1.0
    with pytest.raises(ValueError):
        make_scheme("gto", max_rounds=0)


def test_no_agentic_picks_the_nearest_trusted_neighbour():
    env = _env()
    env.reset_arrays(0)
    na = make_scheme("no-agentic", threshold=0.5)
    na.reset(env, 0)
    obs, mask = env.observations.copy(), env.action_mask.copy()
    lay = env.layout
    rep = lay.nbr_index("reputation")
    # mark every slot but the farthest valid one of row 0 as distrusted
    valid = np.flatnonzero(mask[0, 1:])
    assert valid.size >= 2
    dist = np.hypot(obs[0, lay.nbr_index("dx")], obs[0, lay.nbr_index("dy")])
    far = valid[np.argmax(dist[valid])]
    obs[0, rep[valid]] = 0.1
    obs[0, rep[far]] = 0.9
    obs[1, rep] = 0.0  # row 1: nobody trusted → local
    target, control = na.act(obs, mask)
    assert target[0] == far + 1
    assert target[1] == 0
    assert np.all(control[:, :2] == 0.0)
    assert np.array_equal(control[:, 2:], env.control_high[:, 2:])
    # rows left as observed go to their nearest trusted neighbour
    r = 2
    ok = np.flatnonzero((mask[r, 1:] == 1) & (obs[r, rep] >= 0.5 - 1e-6))
    d = np.hypot(obs[r, lay.nbr_index("dx")], obs[r, lay.nbr_index("dy")])
    assert target[r] == (ok[np.argmin(d[ok])] + 1 if ok.size else 0)


def test_run_json_reports_scheme_stats(capsys):
    from skyfleet.cli import main

    argv = ["run", "--scheme", "gto", "--slots", "10", "--set", 'trust.engine="closed_form"']
    assert main([*argv, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["scheme_stats"]["slots"] == 10 and "cap_hits" in out["scheme_stats"]
    assert scheme_stats(make_scheme("greedy")) is None  # run --json then has no scheme_stats


def _greedy_numpy(scheme, obs, mask):
    """The greedy prediction as numpy arrays (the form `GreedyScheme.act`'s loop follows)."""
    ix, s = scheme._ix, scheme.scales
    bits, cycles = obs[..., ix["bits"]] * s.bits, obs[..., ix["cycles"]] * s.cycles
    rate, nb_cpu = obs[..., ix["nb_rate"]] * s.rate_bps, obs[..., ix["nb_cpu"]] * s.cpu_hz
    nb_backlog = obs[..., ix["nb_backlog"]] * s.time_s
    with np.errstate(all="ignore"):
        tx = bits[..., None] / rate
        t_nb = tx + np.maximum(nb_backlog - tx, 0.0) + cycles[..., None] / nb_cpu
        t_local = obs[..., ix["backlog"]] * s.time_s + cycles / (obs[..., ix["cpu"]] * s.cpu_hz)
    pred = np.where(mask == 1, np.concatenate([t_local[..., None], t_nb], axis=-1), np.inf)
    return np.argmin(np.where(np.isnan(pred), np.inf, pred), axis=-1)


def test_greedy_loop_picks_what_the_numpy_prediction_picks():
    """Over an episode's observations and copies with zeros, −0, NaN, ±inf and ties in them,
    with random masks, batched (E = 2) too: the same targets."""
    env = make_env("baseline", seed=0, n_uav=8)
    env.reset(seed=0)
    scheme = make_scheme("greedy")
    scheme.reset(env, 0)
    rng = np.random.default_rng(1)
    odd = np.array([0.0, -0.0, np.nan, np.inf, -np.inf, -1.0, 1e-30, 0.5], dtype=np.float32)
    for _ in range(60):
        obs, mask = env.observations, env.action_mask
        target, control = scheme.act(obs, mask)
        assert np.array_equal(target, _greedy_numpy(scheme, obs, mask))
        odd_obs = np.stack([obs, obs])
        hit = rng.random(odd_obs.shape) < 0.2
        odd_obs[hit] = rng.choice(odd, int(hit.sum()))
        odd_mask = (rng.random((2, *mask.shape)) < 0.7).astype(np.int8)
        with np.errstate(all="ignore"):
            got, _ = scheme.act(odd_obs, odd_mask)
        assert got.shape == (2, env.n)
        assert np.array_equal(got, _greedy_numpy(scheme, odd_obs, odd_mask))
        env.step_arrays(target, control)
