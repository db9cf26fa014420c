"""The learned schemes (skychain, drl-nobc, bc-madrl, maddpg and the ablations no-chain,
no-trust-reward, no-hybrid): each one's recipe, bundled policy and chain; `run` honouring
`uses_chain`; `train --scheme`; the ablation and convergence experiments."""

import json

import numpy as np
import pytest

from skyfleet.brain.policy import LEARNED, TRAIN_RECIPE, bundled_path, load_policy
from skyfleet.brain.schemes import SCHEMES, make_scheme, scheme_class
from skyfleet.config import load_scenario, replace, scenario_overrides
from skyfleet.errors import UsageError
from skyfleet.experiments import curves, outputs
from skyfleet.experiments.jobs import (
    ABLATION_SCHEMES,
    CONVERGENCE_SCHEMES,
    EXPERIMENTS,
    PAPER_SEVERITY,
    QUICK_TRAIN_EPISODES,
    plan_experiment,
)

TINY = ["--set", "sim.slots=6", "--set", 'trust.engine="closed_form"']
TRAIN_TINY = [
    *("--set", "n_uav=5", "--set", "brain.hidden=[16,16,8]", "--set", "brain.batch_size=16"),
    *("--set", "sim.slots=12", "--set", "brain.warmup_steps=12"),
]


@pytest.mark.parametrize("name", list(LEARNED))
def test_each_learned_scheme_ships_the_policy_of_its_recipe(name):
    spec = LEARNED[name]
    assert SCHEMES[name].endswith(scheme_class(name).__name__)
    assert scheme_class(name).needs_policy
    # the chain the scheme runs with is the one its recipe trains with
    assert spec.uses_chain == ("trust.enabled=false" not in spec.train_sets)
    if spec.bundled is None:  # none shipped: the scheme asks for --policy in one line
        with pytest.raises(UsageError, match=f"scheme '{name}' has no bundled policy"):
            make_scheme(name)
        return
    assert bundled_path(spec.bundled).stat().st_size < 1_000_000
    actor = load_policy("bundled", spec.bundled)
    assert (actor.n_agents, actor.n_targets, actor.obs_dim) == (20, 7, 62)
    assert actor.meta["uses_chain"] is spec.uses_chain
    assert actor.discrete_only is ("brain.discrete_only=true" in spec.train_sets)
    # the recipe flies orbits with one actor for every aircraft, no agent id
    assert not actor.hover and actor.decoding.trajectory == "orbit" and actor.fleet_size is None
    assert actor.meta["episode"] == 300 and actor.meta["train_config"]["seed"] == 0
    scheme = make_scheme(name)
    assert (scheme.name, scheme.uses_chain) == (name, spec.uses_chain)


def test_every_default_scheme_of_an_experiment_runs_without_a_policy_argument():
    for exp in EXPERIMENTS.values():
        if exp.trains:  # convergence trains its own
            assert set(exp.schemes) <= set(LEARNED)
            continue
        for name in exp.schemes:
            assert name not in LEARNED or LEARNED[name].bundled is not None, name


def test_the_recipe_applies_to_any_scenario():
    sets = scenario_overrides(TRAIN_RECIPE)
    on_baseline = load_scenario("baseline", sets)
    assert replace(on_baseline, name="train_baseline") == load_scenario("train_baseline")
    high = load_scenario("high_load", sets)
    assert high.tasks.arrival_rate == 0.9 and high.brain == on_baseline.brain
    assert high.sim.slots == 100 and high.trust.engine == "closed_form"


def test_a_policy_trained_the_other_way_round_is_refused_in_one_line(cli_here, tmp_path):
    nobc = tmp_path / "nobc"  # a (tiny) policy trained without the chain
    r = cli_here(
        "train", *TRAIN_TINY, "--no-chain", "--episodes", "1", "--out", str(nobc), "--quiet"
    )
    assert r.returncode == 0, r.stderr
    with pytest.raises(UsageError, match="trained without the chain; scheme 'skychain' runs with"):
        make_scheme("skychain", policy=str(nobc))
    with pytest.raises(UsageError, match="trained with the chain; scheme 'maddpg' runs without"):
        make_scheme("maddpg", policy=str(bundled_path()))
    r = cli_here("run", "--scheme", "bc-madrl", "--policy", str(nobc), "--slots", "2")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert make_scheme("drl-nobc", policy=str(nobc)).uses_chain is False


@pytest.mark.parametrize(
    ("scheme", "extra", "chain"),
    [
        ("greedy", [], False),  # trust-agnostic: no chain, as in the experiments
        ("greedy", ["--chain"], True),
        ("no-agentic", [], True),
        ("skychain", [], True),
        ("no-trust-reward", [], True),
        ("no-hybrid", ["--no-chain"], False),
    ],
)
def test_run_honours_uses_chain_unless_told_otherwise(cli_here, scheme, extra, chain):
    r = cli_here("run", "--scheme", scheme, *TINY, *extra, "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert (out["scheme"], out["chain"], out["slots"]) == (scheme, chain, 6)


def test_run_chain_flags_and_the_ledger(cli_here, tmp_path):
    r = cli_here("run", "--scheme", "greedy", "--chain", "--no-chain", "--slots", "2")
    assert r.returncode == 2 and "--chain and --no-chain: give one" in r.stderr
    db = tmp_path / "l.db"  # asking for the ledger asks for the chain, for any scheme
    r = cli_here("run", "--scheme", "local", "--slots", "2", "--ledger", str(db), "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["chain"] is True and db.is_file()


def test_train_scheme_applies_its_recipe_changes(cli_here, tmp_path):
    for name in ("bc-madrl", "maddpg"):
        out = tmp_path / name
        r = cli_here("train", "--scheme", name, *TRAIN_TINY, "--episodes", "1", "--out", str(out),
                "--quiet")  # fmt: skip
        assert r.returncode == 0, r.stderr
        sc = load_scenario(str(out / "scenario.toml"))
        want = load_scenario("baseline", [*LEARNED[name].train_sets, "n_uav=5"])
        assert (sc.trust.enabled, sc.reward.w_r) == (want.trust.enabled, want.reward.w_r)
        b, w = sc.brain, want.brain
        assert (b.discrete_only, b.share_critic, b.gumbel_estimator, b.twin_critics) == (
            w.discrete_only,
            w.share_critic,
            w.gumbel_estimator,
            w.twin_critics,
        )
        assert b.hidden == (16, 16, 8)  # --set comes after the scheme's changes
    assert load_scenario(str(tmp_path / "maddpg" / "scenario.toml")).brain.team_reward == 0.0
    r = cli_here("train", "--resume", str(tmp_path / "maddpg"), "--scheme", "maddpg", "--quiet")
    assert r.returncode == 2 and "drop --set, --scheme" in r.stderr
    r = cli_here("train", "--scheme", "gto", "--episodes", "1", "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "--scheme = 'gto': expected one of skychain" in r.stderr


def test_plans_of_the_ablation_and_the_convergence():
    a = plan_experiment("ablation", scenario="high_threat", seeds=2, quick=True)
    assert a.schemes == list(ABLATION_SCHEMES) and len(a.jobs) == 10
    chain = {j.scheme: j.scenario.trust.enabled for j in a.jobs}
    assert chain == {**dict.fromkeys(a.schemes, True), "no-chain": False}
    assert set(a.schemes) == {"skychain", *PAPER_SEVERITY}
    assert {j.policy for j in a.jobs if j.scheme != "no-agentic"} == {"bundled"}
    assert all(j.scenario.adversary == a.jobs[0].scenario.adversary for j in a.jobs)
    c = plan_experiment("convergence", scenario="high_load", seeds=3, quick=True)
    assert c.schemes == list(CONVERGENCE_SCHEMES) and len(c.jobs) == 9
    assert {j.episodes for j in c.jobs} == {QUICK_TRAIN_EPISODES}
    by = {j.scheme: j.scenario for j in c.jobs}
    assert by["skychain"].tasks.arrival_rate == 0.9 and by["skychain"].sim.slots == 100
    assert by["skychain"].brain.warmup_steps == 500 and by["skychain"].trust.enabled
    assert not by["maddpg"].trust.enabled and not by["maddpg"].brain.share_critic
    assert by["maddpg"].brain.gumbel_estimator == "soft"
    full = plan_experiment("convergence", schemes=["no-hybrid"], seeds=1)
    assert full.jobs[0].episodes == 300 and full.jobs[0].scenario.brain.warmup_steps == 1000
    assert plan_experiment("convergence", seeds=1, episodes=7).jobs[0].episodes == 7


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["convergence", "--schemes", "skychain,gto"], "convergence trains learned schemes"),
        (["convergence", "--policy", "skychain=bundled"], "trains its own policies"),
        (["compare", "--quick", "--episodes", "3"], "compare --quick trains nothing"),
        (["convergence", "--episodes", "0"], "--episodes = '0'"),
    ],
)
def test_bad_experiment_input_is_one_line(argv, needle, tmp_path, cli_here):
    r = cli_here("experiment", *argv, "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and needle in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_severity_ranks_the_ablations_by_the_tcr_they_lose():
    def s(tcr, delay):
        return {"tcr": {"mean": tcr, "ci95": 0.0}, "delay_s": {"mean": delay, "ci95": 0.0}}

    got = outputs.severity(
        {"skychain": s(0.9, 3.0), "no-hybrid": s(0.85, 3.5), "no-chain": s(0.6, 4.0)}
    )
    assert [x["scheme"] for x in got] == ["no-chain", "no-hybrid"]
    assert got[0]["tcr_drop"] == pytest.approx(0.3) and got[1]["delay_rise_s"] == pytest.approx(0.5)
    assert got[0]["tcr_ci_overlap"] is False
    wide = {
        "skychain": s(0.9, 3.0),
        "no-hybrid": {**s(0.85, 3.5), "tcr": {"mean": 0.85, "ci95": 0.06}},
    }
    assert outputs.severity(wide)[0]["tcr_ci_overlap"] is True  # 0.05 apart, 0 + 0.06 of CI
    assert outputs.severity({"no-chain": s(0.6, 4.0)}) == []


def test_convergence_summary_of_made_up_curves():
    plan = plan_experiment("convergence", schemes=["skychain"], seeds=2, episodes=30)
    rows = []
    for seed, shift in ((1, 0.0), (2, 2.0)):  # two seeds: rewards −10 … −5 and −8 … −3
        reward = np.linspace(-10.0, -5.0, 30) + shift
        curve = [
            {"episode": i + 1, "reward": r, "tcr": 0.5 + shift / 10, "malicious_share": 0.01}
            for i, r in enumerate(reward)
        ]
        rows.append({"scheme": "skychain", "status": "ok", "seed": seed, "curve": curve})
    summ = curves.summary(plan, rows)
    assert (summ["window"], summ["tail"]) == (2, 5)
    s = summ["schemes"]["skychain"]
    assert s["runs"] == 2 and s["converged"] == 2
    # plateau = mean of the last 5 episodes: the last 5 of linspace(−10, −5, 30) average
    # −5 − 2·(5/29), and the second seed lies 2 above; their t-interval on 2 values
    p1 = -5.0 - 2.0 * 5.0 / 29.0
    assert s["plateau_reward"]["mean"] == pytest.approx(p1 + 1.0)
    assert s["plateau_reward"]["ci95"] == pytest.approx(12.70620474 * 1.0 / 1.0, rel=1e-6)
    assert s["plateau_tcr"]["mean"] == pytest.approx(0.6)
    # the band at episode 1 (moving average of one value): −10 and −8
    assert s["curve"]["reward"]["mean"][0] == pytest.approx(-9.0)
    assert len(s["curve"]["tcr"]["mean"]) == 30


def test_tiny_convergence_and_ablation_runs_write_their_files(cli_here, tmp_path):
    argv = ["experiment", "convergence", "--schemes", "skychain,maddpg", "--seeds", "2"]
    argv += ["--episodes", "2", *TRAIN_TINY, "--json"]
    one = cli_here(
        *argv, "--workers", "1", "--out", str(tmp_path / "a"), "--cache", str(tmp_path / "ca")
    )
    two = cli_here(
        *argv, "--workers", "2", "--out", str(tmp_path / "b"), "--cache", str(tmp_path / "cb")
    )
    assert one.returncode == 0 and two.returncode == 0, one.stderr + two.stderr
    assert json.loads(one.stdout) == json.loads(two.stdout)  # no wall times in the summary
    assert one.stderr.count("\n") == 5 and "[4/4]" in one.stderr
    assert one.stderr.startswith("policies: 4 to train, 0 from")
    lines = (tmp_path / "a" / "convergence.csv").read_text().splitlines()
    assert len(lines) == 1 + 2 * 2 * 2  # (scheme, seed, episode)
    assert (tmp_path / "a" / "convergence.png").read_bytes()[:4] == b"\x89PNG"
    bundled = [f"--policy={n}=bundled" for n in ABLATION_SCHEMES if n != "no-agentic"]
    argv = ["ablation", *TINY, *bundled, "--seeds", "2", "--json", "--out", str(tmp_path / "c")]
    r = cli_here("experiment", *argv)
    assert r.returncode == 0, r.stderr
    summ = json.loads(r.stdout)
    assert set(summ["schemes"]) == set(ABLATION_SCHEMES)
    assert sorted(x["scheme"] for x in summ["severity"]) == sorted(ABLATION_SCHEMES[1:])
    md = (tmp_path / "c" / "ablation.md").read_text()
    assert "Severity, measured" in md and "| no-hybrid | closed_form |" in md
    assert "The paper's order: no-chain > no-trust-reward > no-hybrid > no-agentic." in md


def test_without_quick_each_seed_trains_once_and_the_cache_serves_the_rerun(cli_here, tmp_path):
    """Without --quick a learned scheme flies the policy trained for its seed: trained once
    (the recipe, the user's --set), kept under --cache by recipe hash, reused by a rerun
    (equal results), trained again when the recipe changes; the cached actor is what
    `skyfleet train` gives for that seed."""
    from skyfleet.brain.export import load_actor

    cache = tmp_path / "cache"
    base = ["compare", "--schemes", "local,skychain", "--seeds", "2", *TRAIN_TINY]
    base += ["--set", 'trust.engine="closed_form"', "--episodes", "2", "--cache", str(cache)]
    one = cli_here("experiment", *base, "--json", "--out", str(tmp_path / "a"))
    assert one.returncode == 0, one.stderr
    assert "policies: 2 to train, 0 from" in one.stderr
    assert one.stderr.count("trained skychain seed") == 2
    files = sorted(cache.glob("*.npz"))
    assert [f.name.split("_")[:4] for f in files] == [
        ["skychain", "baseline", "n5", "seed1"],
        ["skychain", "baseline", "n5", "seed2"],
    ]
    rows = (tmp_path / "a" / "compare.csv").read_text()
    assert str(files[0]) in rows and str(files[1]) in rows
    two = cli_here("experiment", *base, "--json", "--out", str(tmp_path / "b"))
    assert two.returncode == 0, two.stderr
    assert "policies: 0 to train, 2 from" in two.stderr and "trained" not in two.stderr
    assert json.loads(one.stdout) == json.loads(two.stdout)
    three = cli_here(
        "experiment", *base, "--set", "brain.lr_actor=0.002", "--out", str(tmp_path / "c")
    )
    assert three.returncode == 0 and "policies: 2 to train, 0 from" in three.stderr
    assert len(list(cache.glob("*.npz"))) == 4 and not list(cache.glob("*.tmp"))
    # the cached seed-1 actor is `skyfleet train`'s for seed 1 on the same recipe
    train = ["--scenario", "train_baseline", "--scheme", "skychain", *TRAIN_TINY]
    train += ["--set", 'trust.engine="closed_form"', "--episodes", "2", "--seed", "1"]
    t = cli_here("train", *train, "--out", str(tmp_path / "t"))
    assert t.returncode == 0, t.stderr
    mine, theirs = load_actor(files[0]), load_actor(tmp_path / "t" / "actor.npz")
    assert mine.arrays.keys() == theirs.arrays.keys()
    for k, v in mine.arrays.items():
        np.testing.assert_array_equal(v, theirs.arrays[k], err_msg=k)


@pytest.mark.slow  # ≈ 23 s: the default suite keeps the cache's own test (trains once, serves)
def test_convergence_and_the_other_experiments_share_the_policy_cache(cli_here, tmp_path):
    """Without --quick a convergence run is the policy training of compare (same scenario,
    seed, recipe): whichever runs first trains it and caches the policy with its log; the
    other reads both. A convergence read from the cache equals one trained afresh."""
    cache = tmp_path / "cache"
    sets = [*TRAIN_TINY, "--set", 'trust.engine="closed_form"', "--episodes", "2"]
    conv = ["convergence", "--schemes", "skychain", "--seeds", "2", *sets, "--json"]
    fresh = cli_here(
        "experiment", *conv, "--cache", str(tmp_path / "c0"), "--out", str(tmp_path / "f")
    )
    assert fresh.returncode == 0, fresh.stderr
    assert "policies: 2 to train, 0 from" in fresh.stderr
    cmp = ["compare", "--schemes", "skychain", "--seeds", "2", *sets, "--cache", str(cache)]
    one = cli_here("experiment", *cmp, "--json", "--out", str(tmp_path / "a"))
    assert one.returncode == 0 and "policies: 2 to train, 0 from" in one.stderr, one.stderr
    assert len(list(cache.glob("*.npz"))) == len(list(cache.glob("*.log.json"))) == 2
    read = cli_here("experiment", *conv, "--cache", str(cache), "--out", str(tmp_path / "r"))
    assert read.returncode == 0, read.stderr
    assert "policies: 0 to train, 2 from" in read.stderr and "[1/" not in read.stderr
    assert json.loads(read.stdout) == json.loads(fresh.stdout)
    f_csv = (tmp_path / "f" / "convergence.csv").read_text()
    assert (tmp_path / "r" / "convergence.csv").read_text() == f_csv
    # and the other way round: convergence's cache serves compare
    two = cli_here(
        "experiment", *cmp[:-1], str(tmp_path / "c0"), "--json", "--out", str(tmp_path / "b")
    )
    assert two.returncode == 0 and "policies: 0 to train, 2 from" in two.stderr, two.stderr
    assert json.loads(two.stdout) == json.loads(one.stdout)


def test_schemes_of_one_recipe_share_one_trained_policy(tmp_path):
    plan = plan_experiment(
        "ablation", schemes=["no-chain", "skychain"], seeds=2, cache=tmp_path / "c"
    )
    plan2 = plan_experiment("compare", schemes=["drl-nobc"], seeds=2, cache=tmp_path / "c")
    # no-chain is drl-nobc (the same recipe): its policies are drl-nobc's files
    nochain = [j.policy for j in plan.jobs if j.scheme == "no-chain"]
    assert nochain == [j.policy for j in plan2.jobs]
    assert [j.scheme for j in plan.trainings] == ["drl-nobc", "drl-nobc", "skychain", "skychain"]
    assert [j.seed for j in plan.trainings] == [1, 2, 1, 2]
    assert all(j.episodes == 300 and not j.scenario.trust.enabled for j in plan.trainings[:2])
    assert all(j.scenario.trust.enabled for j in plan.trainings[2:])
    # a sweep over N trains at each N; one over λ trains once for every point
    a = plan_experiment("sweep-agents", schemes=["skychain"], seeds=1, cache=tmp_path / "c")
    assert [j.scenario.n_uav for j in a.trainings] == [5, 10, 15, 20, 25]
    r = plan_experiment("sweep-arrival", schemes=["skychain"], seeds=1, cache=tmp_path / "c")
    assert len(r.trainings) == 1 and len({j.policy for j in r.jobs}) == 1
    assert r.trainings[0].scenario.tasks.arrival_rate == 0.5  # the scenario's, not a point's


def test_a_learned_scheme_without_a_shipped_policy_asks_for_one(monkeypatch):
    """An install without a scheme's bundled file (LEARNED names none) refuses 'bundled' in one
    line that names the command that trains it, and flies a policy given by path."""
    import dataclasses

    from skyfleet.brain import policy as pol

    monkeypatch.setitem(pol.LEARNED, "maddpg", dataclasses.replace(LEARNED["maddpg"], bundled=None))
    with pytest.raises(UsageError, match="scheme 'maddpg' has no bundled policy") as err:
        make_scheme("maddpg")
    assert "skyfleet train --scheme maddpg" in str(err.value) and "\n" not in str(err.value)
    path = str(bundled_path("maddpg_baseline.npz"))
    assert make_scheme("maddpg", policy=path).uses_chain is False
