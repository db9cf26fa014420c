"""The env in the MARL ecosystem without glue: TorchRL's `PettingZooWrapper` (and its
`SerialEnv` seeding), BenchMARL training MASAC (discrete) and MADDPG (continuous) on the
package's task, and RLlib's `ParallelPettingZooEnv`. Needs the ``torchrl`` extra (RLlib: Ray's
``rllib`` dependencies); skipped where they are missing."""

import numpy as np
import pytest
import torch

import skyfleet
from skyfleet.lacnet.env import STEP_METRICS

torchrl_envs = pytest.importorskip(
    "torchrl.envs", reason='needs the torchrl extra: pip install -e ".[torchrl]"'
)
pytest.importorskip("benchmarl", reason='needs the torchrl extra: pip install -e ".[torchrl]"')

from benchmarl.experiment.callback import Callback  # noqa: E402

from skyfleet.lacnet.marl import GROUP, LacnetTask, slot_metrics, torchrl_env  # noqa: E402

SMALL = {"n_uav": 4, "sim.slots": 10}


@pytest.mark.parametrize("actions", ["discrete", "continuous"])
def test_pettingzoo_wrapper_takes_the_env_as_it_is(actions):
    env = torchrl_envs.PettingZooWrapper(
        skyfleet.make_env("train_baseline", actions=actions), categorical_actions=True
    )
    td = env.rollout(6)
    plain = skyfleet.make_env("train_baseline")
    n, k = plain.n, plain.k
    assert td.shape == (6,)
    assert td[GROUP, "observation"].shape[:2] == (6, n)
    assert td["next", GROUP, "reward"].shape == (6, n, 1)
    for name in STEP_METRICS:
        assert td["next", GROUP, "info", name].shape == (6, n)
    if actions == "discrete":
        mask = td[GROUP, "action_mask"]
        assert mask.dtype.is_floating_point is False and mask[..., 0].all()
        assert mask.gather(-1, td[GROUP, "action"][..., None]).all()  # samples respect it
    else:
        assert td[GROUP, "action"].shape == (6, n, k + 1 + 4)


def test_serial_copies_differ_by_episode_seed_on_the_same_aircraft():
    def make():
        return torchrl_env("train_baseline", "discrete", **SMALL)

    env = torchrl_envs.SerialEnv(2, make)
    env.set_seed(11)
    torch.manual_seed(0)  # the rollout's random actions
    td = env.rollout(3)
    obs = td[GROUP, "observation"].numpy()  # (2, 3, N, obs_dim)
    assert not np.array_equal(obs[0], obs[1])
    cpu = skyfleet.make_env("train_baseline", **SMALL).layout.own_index("cpu_max")
    np.testing.assert_array_equal(obs[0, 0, :, cpu], obs[1, 0, :, cpu])
    again = torchrl_envs.SerialEnv(2, make)
    again.set_seed(11)
    torch.manual_seed(0)
    np.testing.assert_array_equal(again.rollout(3)[GROUP, "observation"].numpy(), obs)


def test_slot_metrics_of_a_rollout_are_the_episode_summary():
    env = torchrl_env("high_threat", "discrete", seed=4, **SMALL)
    td = env.rollout(10)
    assert td["next", "done"][-1].all()
    m = slot_metrics(td)
    s = env._env.summary()
    assert m["tcr"] == pytest.approx(s["tcr"], abs=1e-6)
    assert m["delay_s"] == pytest.approx(s["delay_s"], rel=1e-5)
    assert m["energy_system_j"] == pytest.approx(s["energy_system_j"], rel=1e-5)
    assert m["malicious_share"] == pytest.approx(s["malicious_share"], abs=1e-6)


class Keep(Callback):
    """Keeps each collected batch's and each evaluation rollout's `slot_metrics`."""

    def __init__(self):
        super().__init__()
        self.collected, self.evaluated = [], []

    def on_batch_collected(self, batch):
        self.collected.append(slot_metrics(batch))

    def on_evaluation_end(self, rollouts):
        self.evaluated += [slot_metrics(r) for r in rollouts]


def _experiment(algorithm, continuous, tmp_path):
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig

    cfg = ExperimentConfig.get_from_yaml()
    cfg.max_n_frames = 300
    cfg.off_policy_collected_frames_per_batch = 100
    cfg.off_policy_n_envs_per_worker = 2
    cfg.off_policy_n_optimizer_steps = 5
    cfg.off_policy_train_batch_size = 32
    cfg.off_policy_memory_size = 1000
    cfg.evaluation_interval = 300
    cfg.evaluation_episodes = 1
    cfg.prefer_continuous_actions = continuous
    cfg.render = False
    cfg.loggers = []
    cfg.create_json = True  # BenchMARL evaluates only where something records the result
    cfg.save_folder = str(tmp_path)
    keep = Keep()
    ex = Experiment(
        task=LacnetTask("train_baseline", n_uav=4, **{"sim.slots": 25}),
        algorithm_config=algorithm.get_from_yaml(),
        model_config=MlpConfig.get_from_yaml(),
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=0,
        config=cfg,
        callbacks=[keep],
    )
    ex.run()
    return ex, keep


@pytest.mark.parametrize("algorithm,continuous", [("MasacConfig", False), ("MaddpgConfig", True)])
def test_benchmarl_trains_on_the_task_and_reads_its_metrics(algorithm, continuous, tmp_path):
    from benchmarl import algorithms

    ex, keep = _experiment(getattr(algorithms, algorithm), continuous, tmp_path)
    assert ex.continuous_actions is continuous
    assert ex.total_frames == 300 and len(keep.collected) == 3
    # the evaluation rollouts are whole 25-slot episodes: before training and at its end
    assert len(keep.evaluated) == 2
    for m in keep.collected + keep.evaluated:
        assert 0.0 < m["tcr"] < 1.0 and m["delay_s"] > 0 and m["energy_system_j"] > 0
        assert 0.0 <= m["malicious_share"] <= 1.0
    assert LacnetTask.log_info(ex.test_env.rollout(5)).keys() == {
        f"lacnet/{k}" for k in keep.collected[0]
    }


def test_rllib_parallel_pettingzoo_env_accepts_it():
    pz = pytest.importorskip(
        "ray.rllib.env.wrappers.pettingzoo_env", reason="needs Ray's RLlib (ray[rllib])"
    )
    from ray.rllib.utils.pre_checks.env import check_multiagent_environments

    for actions in ("discrete", "continuous"):
        env = pz.ParallelPettingZooEnv(
            skyfleet.make_env("train_baseline", actions=actions, **SMALL)
        )
        check_multiagent_environments(env)
        obs, _ = env.reset(seed=2)
        done = False
        steps = 0
        while not done:
            act = {a: env.action_space[a].sample() for a in obs}
            obs, rew, _, trunc, _ = env.step(act)
            done, steps = trunc["__all__"], steps + 1
        assert steps == SMALL["sim.slots"]
