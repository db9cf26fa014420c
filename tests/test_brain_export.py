"""The numpy actor runtime: matches torch within 1e-5, imports numpy only, decodes controls to
the env's bounds; `skyfleet run` with a fixed scheme does not import torch."""

import subprocess
import sys

import numpy as np
import pytest
import torch

from skyfleet.brain.export import (  # noqa: E402
    ControlDecoding,
    NumpyActor,
    decode_controls,
    load_actor,
    save_actor,
)
from skyfleet.brain.hybrid_maddpg import HybridMADDPG, LearnerSpec  # noqa: E402
from skyfleet.brain.policy import FORMAT  # noqa: E402
from skyfleet.brain.training import slot_features  # noqa: E402
from skyfleet.config import load_scenario  # noqa: E402
from skyfleet.lacnet.env import LacnetEnv  # noqa: E402

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def env():
    sc = load_scenario("baseline", ["n_uav=6", "sim.slots=5", "trust.engine=closed_form"])
    e = LacnetEnv(sc, seed=0)
    e.reset_arrays(0)
    return e


def _actor_file(tmp_path, env, **flags):
    if flags.pop("slot", False):
        flags.update(slot_index=slot_features(env), slot_actor=True)
    per_agent = {"share_actor": False, "share_critic": False, "slot_actor": False}
    spec = LearnerSpec(
        env.n,
        env.layout.dim,
        env.state_dim,
        env.k + 1,
        hidden=(32, 32, 16),
        **{**per_agent, **flags},
    )
    learner = HybridMADDPG(spec, seed=3)
    arrays = {
        k: v.detach().numpy() for k, v in learner.actor.state_dict().items() if k != "slot_index"
    }
    meta = {
        "n_agents": spec.n_agents,
        "obs_dim": spec.obs_dim,
        "n_targets": spec.n_targets,
        "n_controls": 4,
        "share_actor": spec.share_actor,
        "agent_id": spec.agent_id,
        "discrete_only": spec.discrete_only,
        "hover": spec.hover,
        "slot_index": spec.slot_index if spec.slot_actor else None,
        "zero_features": list(spec.zero_features),
        "decoding": ControlDecoding.from_env(env),
    }
    return learner, save_actor(tmp_path / "actor.npz", arrays, meta)


@pytest.mark.parametrize(
    "flags",
    [
        {},
        {"share_actor": True},
        {"discrete_only": True},
        {"hover": True},
        {"share_actor": True, "zero_features": (8, 20)},
        {"share_actor": True, "agent_id": False},
        {"slot": True},
        {"slot": True, "share_actor": True, "agent_id": False},
        {"slot": True, "share_actor": True, "zero_features": (8, 20)},
    ],
)
def test_numpy_actor_matches_torch(tmp_path, env, flags):
    learner, path = _actor_file(tmp_path, env, **flags)
    actor = load_actor(path)
    assert actor.obs_dim == env.layout.dim
    rng = np.random.default_rng(0)
    b = 64
    obs = rng.normal(size=(b, env.n, env.layout.dim)).astype(np.float32)
    mask = rng.integers(0, 2, (b, env.n, env.k + 1)).astype(np.int8)
    mask[..., 0] = 1
    logits_t, oh_t, u_t = learner.run_actor(
        learner.actor, torch.from_numpy(obs), torch.from_numpy(mask)
    )
    agents = np.tile(np.arange(env.n), b)
    logits_n, u_n = actor.forward(
        obs.reshape(-1, env.layout.dim), mask.reshape(-1, env.k + 1), agents
    )
    lt = logits_t.transpose(0, 1).reshape(-1, env.k + 1).detach().numpy()
    ut = u_t.transpose(0, 1).reshape(-1, 4).detach().numpy()
    live = mask.reshape(-1, env.k + 1) == 1
    np.testing.assert_allclose(logits_n[live], lt[live], atol=1e-5, rtol=0)
    np.testing.assert_allclose(u_n, ut, atol=1e-5, rtol=0)
    np.testing.assert_array_equal(
        np.argmax(logits_n, 1), oh_t.transpose(0, 1).reshape(-1, env.k + 1).argmax(1).numpy()
    )
    # single-observation call
    target, control = actor(obs[0, 2], mask[0, 2], agent=2)
    assert target == int(oh_t[2, 0].argmax()) and mask[0, 2, target] == 1
    assert control.shape == (4,)


def test_an_actor_without_agent_ids_flies_any_fleet_size(tmp_path, env):
    """A shared actor without the one-hot id is one function of the observation: every agent
    index gives the same decision, its input is the observation alone, and it runs on a fleet
    of another size with the same neighbour slots; an actor with ids is refused there."""
    from skyfleet.brain.policy import PolicyScheme
    from skyfleet.errors import UsageError

    learner, path = _actor_file(tmp_path, env, share_actor=True, agent_id=False)
    assert learner.spec.actor_in == env.layout.dim  # no id columns
    actor = load_actor(path)
    assert actor.fleet_size is None
    obs = np.random.default_rng(1).normal(size=(5, env.layout.dim)).astype(np.float32)
    mask = np.ones((5, env.k + 1), np.int8)
    same = [actor.forward(obs, mask, np.full(5, i)) for i in (0, 3, 40)]
    for logits, u in same[1:]:
        np.testing.assert_array_equal(logits, same[0][0])
        np.testing.assert_array_equal(u, same[0][1])
    big = LacnetEnv(load_scenario("baseline", ["n_uav=10", "sim.slots=3"]), seed=0)
    big.reset_arrays(0)
    scheme = PolicyScheme(actor)
    scheme.reset(big, 0)
    target, control = scheme.act(big.observations, big.action_mask)
    assert target.shape == (10,) and control.shape == (10, 4)
    with_ids = load_actor(_actor_file(tmp_path, env, share_actor=True)[1])
    assert with_ids.fleet_size == env.n
    with pytest.raises(UsageError, match=r"aircraft 6 \(scenario has 10\)"):
        PolicyScheme(with_ids).reset(big, 0)


def test_controls_decode_to_the_env_bounds(env):
    dec = ControlDecoding.from_env(env)
    obs = env.observations
    lo = decode_controls(-np.ones((env.n, 4)), obs, dec)
    hi = decode_controls(np.ones((env.n, 4)), obs, dec)
    np.testing.assert_allclose(lo, env.control_low, rtol=1e-6)
    np.testing.assert_allclose(hi, env.control_high, rtol=1e-6)


def test_bad_files_are_refused(tmp_path):
    with pytest.raises(ValueError, match="not a skyfleet actor"):
        NumpyActor({}, {"format": "other"})
    assert FORMAT.startswith("skyfleet-actor/")


def test_load_actor_imports_numpy_only(tmp_path, env):
    _, path = _actor_file(tmp_path, env)
    code = (
        "import sys; from skyfleet.brain.export import load_actor; import numpy as np;"
        f"a = load_actor({str(path)!r}); t, c = a(np.zeros(a.obs_dim, np.float32));"
        "bad = [m for m in ('torch', 'pettingzoo', 'gymnasium', 'rerun') if m in sys.modules];"
        "assert not bad, bad; print(t, c.shape)"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "(4,)" in r.stdout


def test_fixed_scheme_run_and_policy_scheme_do_not_import_torch(tmp_path, env):
    _, path = _actor_file(tmp_path, env)
    code = (
        "import sys\n"
        "from skyfleet.cli import main\n"
        "assert main(['run', '--scheme', 'greedy', '--slots', '3', '--json',"
        " '--set', 'trust.engine=closed_form']) == 0\n"
        "from skyfleet.brain.policy import load_scheme_policy\n"
        "from skyfleet.lacnet.env import LacnetEnv\n"
        "from skyfleet.config import load_scenario\n"
        "sc = load_scenario('baseline', ['n_uav=6', 'sim.slots=5', 'trust.engine=closed_form'])\n"
        "e = LacnetEnv(sc, seed=0); e.reset_arrays(0)\n"
        f"s = load_scheme_policy({str(path)!r}, e); s.reset(e, 0)\n"
        "t, c = s.act(e.observations, e.action_mask); e.step_arrays(t, c)\n"
        "assert 'torch' not in sys.modules, 'torch imported'\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
