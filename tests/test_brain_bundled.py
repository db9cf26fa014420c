"""The bundled policy ships in the package and runs without torch on the baseline scenario."""

import subprocess
import sys

import numpy as np
import pytest
from scipy import stats

from skyfleet.brain.policy import bundled_path, load_policy


def test_bundled_policy_is_shipped_and_fits_the_baseline():
    assert bundled_path().is_file()
    actor = load_policy("bundled")
    assert (actor.n_agents, actor.n_targets, actor.obs_dim) == (20, 7, 62)
    assert bundled_path().stat().st_size < 1_000_000
    # the hybrid actor of `train_baseline`: the continuous head with live orbits, no agent id
    assert not actor.discrete_only and not actor.hover
    assert actor.decoding.trajectory == "orbit" and actor.fleet_size is None


def test_skychain_scheme_runs_the_bundled_policy_without_torch():
    code = (
        "import sys, numpy as np\n"
        "from skyfleet.brain.schemes import make_scheme\n"
        "from skyfleet.config import load_scenario\n"
        "from skyfleet.lacnet.env import LacnetEnv\n"
        "sc = load_scenario('baseline', ['sim.slots=5', 'trust.engine=closed_form'])\n"
        "env = LacnetEnv(sc, seed=0); env.reset_arrays(0)\n"
        "s = make_scheme('skychain'); s.reset(env, 0)\n"
        "for _ in range(5):\n"
        "    t, c = s.act(env.observations, env.action_mask)\n"
        "    assert np.all(env.action_mask[np.arange(env.n), t] == 1)\n"
        "    tol = 1e-6 * np.abs(env.control_high)  # f_max comes back through float32 obs\n"
        "    assert np.all(c >= env.control_low - tol) and np.all(c <= env.control_high + tol)\n"
        "    env.step_arrays(t, c)\n"
        "assert 'torch' not in sys.modules\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]


def test_export_of_the_bundled_policy_round_trips(tmp_path, cli):
    out = tmp_path / "a.npz"
    r = cli("export", "--policy", "bundled", "--out", str(out))
    assert r.returncode == 0, r.stderr
    a, b = load_policy("bundled"), load_policy(out)
    obs = np.random.default_rng(0).normal(size=(20, 62)).astype(np.float32)
    ta, ca = a.act_batch(obs)
    tb, cb = b.act_batch(obs)
    np.testing.assert_array_equal(ta, tb)
    np.testing.assert_array_equal(ca, cb)


def test_policy_shape_error_names_each_dimension_in_one_line(cli):
    import skyfleet
    from skyfleet.brain.policy import check_shape
    from skyfleet.errors import UsageError

    env = skyfleet.make_env("baseline", seed=0, **{"trust.engine": "closed_form"})
    check_shape(20, 6, 62, env, "p.npz")  # the bundled shape fits the baseline
    with pytest.raises(UsageError) as err:
        check_shape(20, 6, 61, env, "p.npz")
    assert str(err.value) == (
        "p.npz: policy shape does not match the scenario: observation size 61 (scenario has 62)"
    )
    with pytest.raises(UsageError, match=r"aircraft 21 \(scenario has 20\), neighbour slots 5"):
        check_shape(21, 5, 62, env, "p.npz")
    r = cli("run", "--scheme", "skychain", "--policy", "bundled", "--set", "comms.neighbor_slots=5")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert "neighbour slots 6 (scenario has 5), observation size 62 (scenario has" in r.stderr


def test_scenario_list_names_every_shipped_scenario_and_sweep(cli):
    r = cli("scenario", "list")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.split("\n")
    assert lines[:4] == ["baseline", "high_load", "high_threat", "train_baseline"]
    assert {"sweep arrival_rate", "sweep density", "sweep n_uav"} <= set(lines)


@pytest.mark.slow
def test_bundled_policy_figures_over_six_seeds():
    """The README's figure: the bundled policy on the baseline, closed-form chain, 1000 slots,
    seeds 1-6 gives TCR 0.882 ± 0.020 (mean ± 95 % CI) and 0.03 % of offloads to malicious
    nodes. The band: the mean within ±0.03 of 0.882, every seed above greedy's mean (0.774,
    with the chain), and under 0.5 % malicious share on every seed."""
    import skyfleet
    from skyfleet.brain.schemes import make_scheme

    tcr, mal = [], []
    for seed in range(1, 7):
        env = skyfleet.make_env(
            "baseline", seed=seed, **{"trust.engine": "closed_form", "sim.slots": 1000}
        )
        s = make_scheme("skychain", policy="bundled")
        env.reset_arrays(seed)
        s.reset(env, seed)
        for _ in range(1000):
            env.step_arrays(*s.act(env.observations, env.action_mask))
        out = env.summary()
        tcr.append(out["tcr"])
        mal.append(out["malicious_share"])
    m = float(np.mean(tcr))
    half = stats.t.ppf(0.975, 5) * np.std(tcr, ddof=1) / np.sqrt(6)
    assert abs(m - 0.882) < 0.03, (tcr, half)
    assert min(tcr) > 0.774 and max(mal) < 0.005, (tcr, mal)
