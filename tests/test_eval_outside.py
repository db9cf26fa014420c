"""`skyfleet eval --policy module:function` and `evaluate(policy, scenario, …)`: an outside
callable scored exactly as a bundled scheme is (same episodes, same JSON), and every bad
--policy a single line with exit status 2."""

import json

import numpy as np
import pytest

from skyfleet.brain.policy import CallableScheme, load_callable
from skyfleet.commands.eval import evaluate
from skyfleet.config import load_scenario

FIXTURE = "tests/fixtures/outside_policy.py"
QUICK = ("--scenario", "baseline", "--slots", "5")


def _json(cli, *args):
    r = cli("eval", *QUICK, *args, "--json")
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads(r.stdout)


def test_outside_policy_gives_the_keys_of_a_bundled_scheme(cli):
    outside = _json(cli, "--policy", f"{FIXTURE}:policy", "--episodes", "1")
    bundled = _json(cli, "--policy", "bundled", "--episodes", "1")
    assert outside.keys() == bundled.keys()
    assert outside["per_episode"][0].keys() == bundled["per_episode"][0].keys()
    assert outside["policy"] == outside["scheme"] == f"{FIXTURE}:policy"
    assert outside["offloaded"] > 0 and outside["invalid_actions"] == 0


def test_an_outsider_flying_a_scheme_scores_what_the_scheme_scores(cli):
    outside = _json(cli, "--policy", f"{FIXTURE}:local", "--episodes", "2")
    local = _json(cli, "--scheme", "local", "--episodes", "2")
    for d in (outside, local):
        for k in ("wall_s", "scheme", "policy"):
            d.pop(k)
    assert outside == local


def test_python_evaluate_takes_a_callable_and_a_scenario_name():
    sc = load_scenario("baseline", ["sim.slots=5", "trust.engine=closed_form"])
    spec = load_callable(f"{FIXTURE}:policy")
    a = evaluate(spec.policy, sc, seed=3, episodes=2)
    b = evaluate(CallableScheme(spec.policy), sc, seed=3, episodes=2)
    for d in (a, b):
        d.pop("wall_s")
    assert a == b and [p["episode_seed"] for p in a["per_episode"]] == [3, 4]

    def continuous(obs, mask):
        # score 1 on the local slot, u = 0: mid-range speed, radius, power and CPU
        out = np.zeros((*obs.shape[:-1], mask.shape[-1] + 4))
        out[..., 0] = 1.0
        return out

    c = evaluate(continuous, sc, seed=3, actions="continuous")
    assert c["offloaded"] == 0 and c["tasks"] > 0
    with pytest.raises(Exception, match="actions = 'joint': expected one of"):
        evaluate(continuous, sc, actions="joint")


@pytest.mark.parametrize(
    "policy,extra,message",
    [
        ("nosuch.module:policy", (), "cannot import nosuch.module (ModuleNotFoundError"),
        (f"{FIXTURE}:missing", (), f"{FIXTURE} has no attribute 'missing'"),
        ("tests/fixtures/none.py:policy", (), "no such file tests/fixtures/none.py"),
        (f"{FIXTURE}:wrong_shape", (), "its hybrid actions cannot be read"),
        (f"{FIXTURE}:K", (), "not a callable"),
        (
            f"{FIXTURE}:policy",
            ("--actions", "continuous"),
            "continuous actions cannot be read (shape (20,): expected (20, 11))",
        ),
        ("bundled", ("--actions", "discrete"), "--actions: only an outside policy"),
    ],
)
def test_a_bad_policy_is_one_line_and_exit_2(cli, policy, extra, message):
    r = cli("eval", *QUICK, "--policy", policy, *extra)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr
    assert message in lines[0]
