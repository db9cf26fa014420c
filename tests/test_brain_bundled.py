"""The bundled policy ships in the package and runs without torch on the baseline scenario."""

import subprocess
import sys

import numpy as np

from skyfleet.brain.policy import bundled_path, load_policy


def test_bundled_policy_is_shipped_and_fits_the_baseline():
    assert bundled_path().is_file()
    actor = load_policy("bundled")
    assert (actor.n_agents, actor.n_targets, actor.obs_dim) == (20, 7, 62)
    assert bundled_path().stat().st_size < 1_000_000
    # the hybrid actor of `train_baseline`: the continuous head is there (trajectory held)
    assert not actor.discrete_only and actor.hover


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
