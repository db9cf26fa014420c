"""Training loop and CLI: determinism under a seed, checkpoints and --resume, the CSV log,
export/eval round trip, one-line errors for a policy of another shape."""

import csv
import json

import numpy as np
import pytest
import torch

from skyfleet.brain.policy import load_policy, resolve_checkpoint  # noqa: E402
from skyfleet.brain.training import CSV_FIELDS, TrainConfig, Trainer  # noqa: E402
from skyfleet.config import load_scenario  # noqa: E402
from skyfleet.errors import UsageError

SETS = ["n_uav=5", "trust.engine=closed_form", "brain.hidden=[16,16,8]", "brain.batch_size=16"]
CLI_SETS = [x for s in SETS for x in ("--set", s)]


def _trainer(out=None, episodes=2, seed=0, sets=()):
    sc = load_scenario("baseline", [*SETS, "brain.warmup_steps=12", "brain.update_every=2", *sets])
    cfg = TrainConfig(episodes=episodes, episode_slots=12, seed=seed, checkpoint_every=1)
    return Trainer(sc, cfg, out)


def _strip(rows):
    nan = lambda v: None if isinstance(v, float) and v != v else v  # noqa: E731 - NaN == NaN
    return [{k: nan(v) for k, v in r.items() if k != "wall_s"} for r in rows]


def test_same_seed_same_training_and_another_seed_differs():
    a, b, c = _trainer(), _trainer(), _trainer(seed=1)
    ra, rb, rc = a.run(), b.run(), c.run()
    assert _strip(ra) == _strip(rb)
    assert ra[-1]["updates"] > 0
    for p, q in zip(a.learner.actor.parameters(), b.learner.actor.parameters(), strict=True):
        assert torch.equal(p, q)
    assert _strip(ra) != _strip(rc)


def test_checkpoint_round_trip_and_resume(tmp_path):
    out = tmp_path / "run"
    tr = _trainer(out, episodes=2)
    tr.run()
    ckpt = resolve_checkpoint(out)
    assert ckpt.name == "ep_000002.pt"
    data = torch.load(ckpt, weights_only=False)
    assert data["episode"] == 2 and data["env_steps"] == 24
    assert "torch" in data["versions"] and "[brain]" in data["scenario_toml"]
    res = Trainer.resume(out, episodes=3)
    assert (res.episode, res.env_steps) == (2, 24)
    for p, q in zip(res.learner.actor.parameters(), tr.learner.actor.parameters(), strict=True):
        assert torch.equal(p, q)
    for p, q in zip(
        res.learner.critic_targ.parameters(), tr.learner.critic_targ.parameters(), strict=True
    ):
        assert torch.equal(p, q)
    assert (
        res.learner.opt_critic.state_dict()["state"].keys()
        == tr.learner.opt_critic.state_dict()["state"].keys()
    )
    assert res.rng_explore.bit_generator.state == tr.rng_explore.bit_generator.state
    res.run()
    rows = list(csv.DictReader(open(out / "train.csv")))
    assert [int(r["episode"]) for r in rows] == [1, 2, 3]
    assert tuple(rows[0].keys()) == CSV_FIELDS
    assert resolve_checkpoint(out).name == "ep_000003.pt"
    # the exported actor (actor.npz) equals the checkpoint's actor
    a_npz, a_ckpt = load_policy(out / "actor.npz"), load_policy(out)
    for k in a_ckpt.arrays:
        np.testing.assert_array_equal(a_npz.arrays[k], a_ckpt.arrays[k])


def test_cli_train_export_eval(tmp_path, cli_here):
    out = tmp_path / "t"
    r = cli_here(
        "train",
        *CLI_SETS,
        "--episodes",
        "2",
        "--episode-slots",
        "10",
        "--warmup",
        "10",
        "--hover",
        "--update-every",
        "2",
        "--per-agent",
        "--out",
        str(out),
        "--quiet",
    )
    assert r.returncode == 0, r.stderr
    # the learning shorthands are brain-section values of the resolved scenario
    brain = load_scenario(str(out / "scenario.toml")).brain
    assert (brain.hover, brain.update_every, brain.warmup_steps) == (True, 2, 10)
    assert not brain.share_actor and not brain.share_critic and not brain.discrete_only
    r = cli_here("train", "--resume", str(out), "--episodes", "3", "--hover", "--quiet")
    assert r.returncode == 2 and "--resume keeps the run's own scenario" in r.stderr
    r = cli_here("train", "--resume", str(out), "--episodes", "3", "--quiet")
    assert r.returncode == 0, r.stderr
    assert len(list(csv.DictReader(open(out / "train.csv")))) == 3
    r = cli_here("export", "--policy", str(out), "--out", str(tmp_path / "a.npz"))
    assert r.returncode == 0, r.stderr
    r = cli_here(
        "eval",
        "--policy",
        str(tmp_path / "a.npz"),
        *CLI_SETS,
        "--slots",
        "8",
        "--episodes",
        "2",
        "--json",
    )
    assert r.returncode == 0, r.stderr
    ev = json.loads(r.stdout)
    r = cli_here("run", "--scheme", "greedy", *CLI_SETS, "--slots", "8", "--json")
    run_keys = set(json.loads(r.stdout))
    assert run_keys - {"ledger"} <= set(ev)
    assert ev["episodes"] == 2 and len(ev["per_episode"]) == 2 and ev["slots"] == 8
    per = ev["per_episode"]  # eval reports the mean of the episodes' own rates
    assert all(e["tcr"] == pytest.approx(e["completed"] / e["tasks"], abs=1e-15) for e in per)
    assert ev["tcr"] == pytest.approx((per[0]["tcr"] + per[1]["tcr"]) / 2, abs=1e-15)
    assert [e["episode_seed"] for e in per] == [per[0]["episode_seed"], per[0]["episode_seed"] + 1]
    # a directory, a checkpoint file and the npz give the same actor
    ckpt = next((out / "checkpoints").glob("ep_*.pt"))
    r2 = cli_here(
        "eval", "--policy", str(ckpt), *CLI_SETS, "--slots", "8", "--episodes", "2", "--json"
    )
    assert json.loads(r2.stdout)["tcr"] == ev["tcr"]


@pytest.mark.parametrize(
    "other, word",
    [
        (["--set", "n_uav=6"], "aircraft 5 (scenario has 6)"),
        (["--set", "comms.neighbor_slots=4"], "neighbour slots 6 (scenario has 4)"),
    ],
)
def test_policy_of_another_shape_fails_in_one_line(tmp_path, cli_here, other, word):
    out = tmp_path / "t"
    _trainer(out, episodes=1).run()
    r = cli_here("eval", "--policy", str(out), *CLI_SETS, *other, "--slots", "3")
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and word in lines[0], r.stderr


def test_cli_usage_errors_are_one_line(tmp_path, cli_here):
    r = cli_here("eval", "--policy", str(tmp_path / "missing.npz"))
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    r = cli_here("eval", "--policy", str(tmp_path / "junk.npz"))
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    (tmp_path / "d").mkdir()
    r = cli_here("eval", "--policy", str(tmp_path / "d"))
    assert r.returncode == 2 and "no checkpoint" in r.stderr
    r = cli_here("train", "--episodes", "1")
    assert r.returncode == 2 and "--out" in r.stderr
    r = cli_here("export", "--policy", "bundled", "--out", str(tmp_path / "x.txt"))
    assert r.returncode == 2 and ".npz" in r.stderr


def test_shrunk_training_run_beats_its_start_and_the_fixed_baselines():
    """4 aircraft, 12 episodes × 40 slots: from a plain init (mid-range power and CPU), the
    learner must beat its own untrained policy and the `random` and `local` schemes on
    held-out episodes (measured margins ≈ 5-7 reward units over 3 training seeds)."""
    import dataclasses

    from skyfleet.brain.export import NumpyActor
    from skyfleet.brain.hybrid_maddpg import HybridMADDPG
    from skyfleet.brain.policy import PolicyScheme, actor_arrays
    from skyfleet.brain.schemes import make_scheme
    from skyfleet.lacnet.env import LacnetEnv

    sc = load_scenario(
        "baseline",
        [
            "n_uav=4",
            "tasks.n_devices=10",
            "trust.engine=closed_form",
            "brain.hidden=[32,32,16]",
            "brain.batch_size=32",
            "brain.lr_actor=1e-3",
            "brain.gamma=0.9",
            "brain.warmup_steps=80",
            "brain.anneal_episodes=10",
            "brain.team_reward=1.0",
            "brain.hover=true",
            "brain.critic_warmup=100",
        ],
    )
    cfg = TrainConfig(episodes=12, episode_slots=40, seed=0)
    tr = Trainer(sc, cfg, None)
    tr.learner = HybridMADDPG(dataclasses.replace(tr.spec, u_init=None), seed=0)

    def evaluate(scheme):
        env = LacnetEnv(tr.scenario, seed=0)
        total = 0.0
        for s in range(3):
            env.reset_arrays(1000 + s)
            scheme.reset(env, s)
            for _ in range(tr.scenario.sim.slots):
                total += env.step_arrays(*scheme.act(env.observations, env.action_mask)).mean()
        return total / 3

    policy = lambda: PolicyScheme(NumpyActor(*actor_arrays(tr.checkpoint())))  # noqa: E731
    before = evaluate(policy())
    tr.run()
    after = evaluate(policy())
    assert after > before + 2.0
    assert after > evaluate(make_scheme("random")) + 2.0
    assert after > evaluate(make_scheme("local"))


def test_train_no_chain_then_drl_nobc_runs_it(cli_here, tmp_path):
    """`train --no-chain` writes a policy that knows it was trained without the chain; `run
    --scheme drl-nobc` flies it with the chain off."""
    out = tmp_path / "nobc"
    r = cli_here(
        "train",
        *CLI_SETS,
        "--set",
        "brain.warmup_steps=10",
        "--episode-slots",
        "10",
        "--episodes",
        "1",
        "--no-chain",
        "--out",
        str(out),
        "--quiet",
    )
    assert r.returncode == 0, r.stderr
    assert load_scenario(str(out / "scenario.toml")).trust.enabled is False
    assert load_policy(resolve_checkpoint(out)).meta["uses_chain"] is False
    r = cli_here("run", "--scheme", "drl-nobc", "--policy", str(out), *CLI_SETS, "--no-chain",
            "--slots", "6", "--json")  # fmt: skip
    assert r.returncode == 0, r.stderr
    ran = json.loads(r.stdout)
    assert ran["scheme"] == "drl-nobc" and ran["chain"] is False and ran["slots"] == 6
    # the scheme runs without the chain even when --no-chain is not given (run and eval)
    r = cli_here("run", "--scheme", "drl-nobc", "--policy", str(out), *CLI_SETS, "--slots", "3",
            "--json")  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["chain"] is False
    r = cli_here("eval", "--policy", str(out), *CLI_SETS, "--slots", "3", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["scheme"] == "drl-nobc" and json.loads(r.stdout)["chain"] is False
    r = cli_here("eval", "--policy", str(out), *CLI_SETS, "--slots", "3", "--chain", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["chain"] is True  # told otherwise
    # a scheme that runs with the chain refuses a policy trained without it
    r = cli_here("run", "--scheme", "skychain", "--policy", str(out), *CLI_SETS, "--slots", "2")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert "trained without the chain" in r.stderr


def test_batched_episodes_run_the_single_envs_worlds_with_its_update_count(tmp_path):
    """brain.num_envs = 4: episode k's world is the single trainer's episode k (the same
    hardware and episode seed), an update round still comes every `update_every` transitions
    (the single trainer's counts at the rounds' ends), the last round runs the episodes left,
    and a checkpoint is written when a round crosses a multiple of `checkpoint_every`."""
    single = _trainer(episodes=6)
    batched = _trainer(tmp_path, episodes=6, sets=["brain.num_envs=4"])
    assert batched.vec is not None and batched.vec.num_envs == 4
    seeds = [batched.episode_seed(k) for k in range(4)]
    obs = batched.vec.reset_arrays(seeds)
    for k, s in enumerate(seeds):
        np.testing.assert_array_equal(obs[k], single.env.reset_arrays(s))
    one, four = single.run(), batched.run()
    assert [r["episode"] for r in four] == [1, 2, 3, 4, 5, 6]
    # 12 slots an episode; updates from one batch (16 transitions) on, a round every 2:
    # 48 transitions by the first round's end, (48 − 16)/2 + 1 = 17 rounds; 72, 29 rounds
    assert [(r["env_steps"], r["updates"]) for r in four] == [(48, 17)] * 4 + [(72, 29)] * 2
    assert [(r["env_steps"], r["updates"]) for r in one[3::2]] == [(48, 17), (72, 29)]
    # checkpoint_every = 1: both rounds crossed a multiple, the last one wrote episode 6
    assert sorted(p.name for p in (tmp_path / "checkpoints").glob("ep_*.pt"))[-1] == "ep_000006.pt"
    with open(tmp_path / "train.csv") as f:
        assert [int(r["episode"]) for r in csv.DictReader(f)] == [1, 2, 3, 4, 5, 6]


def test_batched_episodes_refuse_the_real_chain_in_one_line():
    msg = 'brain.num_envs = 2: .*closed-form chain or none .*"pbft"'
    with pytest.raises(UsageError, match=msg):
        _trainer(sets=["brain.num_envs=2", "trust.engine=pbft"])


def test_tensorboard_scalars_read_back_with_tensorboards_reader(tmp_path, cli_here):
    """Three episodes with --tensorboard: tensorboard's own event reader finds every episode's
    reward, metrics, losses and exploration, equal to the CSV log's rows."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from skyfleet.brain.training import BOARD_TAGS

    out, board = tmp_path / "t", tmp_path / "tb"
    r = cli_here(
        "train", *CLI_SETS, "--episodes", "3", "--episode-slots", "10", "--warmup", "10",
        "--update-every", "2", "--out", str(out), "--tensorboard", str(board), "--quiet",
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    with open(out / "train.csv") as f:
        rows = list(csv.DictReader(f))
    acc = EventAccumulator(str(board))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    for key in ("reward", "tcr", "delay_s", "energy_task_j", "actor_loss", "critic_loss",
                "temperature", "noise_std"):  # fmt: skip
        assert BOARD_TAGS[key] in tags, key
    for key, tag in BOARD_TAGS.items():
        if tag not in tags:
            assert all(float(row[key]) != float(row[key]) for row in rows), key  # all NaN
            continue
        events = acc.Scalars(tag)
        want = {int(row["episode"]): float(row[key]) for row in rows if row[key] != "nan"}
        assert {e.step: e.value for e in events} == pytest.approx(want, rel=1e-5), key
    assert [e.step for e in acc.Scalars("episode/reward")] == [1, 2, 3]


def test_tensorboard_without_the_package_is_one_line(tmp_path):
    """Where tensorboard is not installed: one line naming what to install, nothing trained
    (the package is hidden from this run by a path entry that shadows it)."""
    shadow = tmp_path / "shadow" / "tensorboard"
    shadow.mkdir(parents=True)
    (shadow / "__init__.py").write_text("raise ImportError('tensorboard is not installed')\n")
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(shadow.parent), str(root)]))
    r = subprocess.run(
        [sys.executable, "-m", "skyfleet", "train", *CLI_SETS, "--episodes", "1",
         "--out", str(tmp_path / "o"), "--tensorboard", str(tmp_path / "tb")],
        capture_output=True, text=True, env=env, cwd=root, timeout=300,
    )  # fmt: skip
    assert r.returncode == 2
    assert "pip install 'skyfleet[tensorboard]'" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()
