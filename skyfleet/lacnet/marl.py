"""The LACNet env for TorchRL and BenchMARL (the ``torchrl`` extra: ``pip install
"skyfleet[torchrl]"``).

- `torchrl_env(scenario, actions=…)`: TorchRL's `PettingZooWrapper` around `make_env` — the
  env as TorchRL's `EnvBase`, one group ``"uav"`` of N agents, the global `state()` under
  ``"state"``, the mask under ``("uav", "action_mask")`` in the discrete mode, the slot's
  `STEP_METRICS` under ``("uav", "info", …)``.
- `LacnetTask(scenario, …)`: a BenchMARL task (a `TaskClass`, built like its PettingZoo tasks)
  for any of its algorithms: discrete ones (MASAC, QMIX, MAPPO …) fly the ``"discrete"`` mode,
  continuous ones (MADDPG, IDDPG, MASAC …) the ``"continuous"`` one. Every copy BenchMARL builds
  of it (its `SerialEnv` of workers, its evaluation env) flies the same aircraft (the hardware
  seed) on its own episodes (episode seeds spawned from the experiment's seed and the copy's
  index), as Gymnasium's seeding asks.
- `slot_metrics(batch)`: the TCR, delay, energy and malicious share of the slots in a collected
  batch, from their infos (what `LacnetTask.log_info` hands BenchMARL's loggers).

Nothing here is imported by the rest of skyfleet; importing it without the extra raises an
ImportError that names the extra.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from typing import Any

import numpy as np

try:
    from benchmarl.environments.pettingzoo.common import PettingZooClass
    from tensordict import TensorDictBase
    from torchrl.envs import EnvBase, PettingZooWrapper
except ImportError as err:  # pragma: no cover - the extra is missing
    raise ImportError(
        f"skyfleet.lacnet.marl needs the torchrl extra ({err.name} is missing): "
        'pip install "skyfleet[torchrl]"'
    ) from err

from skyfleet.config import Scenario, load_scenario, replace
from skyfleet.lacnet.env import STEP_METRICS, make_env

GROUP = "uav"
"""The one agent group (TorchRL groups agents ``uav_i`` under their prefix)."""


def torchrl_env(
    scenario: str | Scenario = "train_baseline",
    actions: str = "discrete",
    seed: int | None = None,
    device: str = "cpu",
    hardware_seed: int | None = None,
    team_reward: float = 0.0,
    state_neighbours: bool = False,
    **overrides: Any,
) -> PettingZooWrapper:
    """`make_env(scenario, actions=…, …)` as a TorchRL env (categorical discrete actions, the
    state returned). `seed` is the first episode's (TorchRL resets with it); the hardware comes
    from `hardware_seed` (default: the scenario's seed), so envs with other seeds fly the same
    aircraft."""
    env = make_env(
        scenario,
        seed=hardware_seed,
        actions=actions,
        team_reward=team_reward,
        state_neighbours=state_neighbours,
        **overrides,
    )
    return PettingZooWrapper(
        env, categorical_actions=True, return_state=True, seed=seed, device=device
    )


def slot_metrics(batch: TensorDictBase) -> dict[str, float]:
    """Of the slots in `batch` (any leading shape): their TCR (completed / tasks counted),
    mean delay per task (s), fleet energy per slot (J) and malicious share of offloads — the
    definitions of `skyfleet run`'s keys, over these slots instead of one episode."""
    info = batch.get(("next", GROUP, "info"), None)
    if info is None:
        info = batch.get((GROUP, "info"))
    # the figures are fleet-wide, the same in every agent's info: read agent 0's
    tot = {k: float(info.get(k)[..., 0].sum()) for k in STEP_METRICS}
    slots = max(int(np.prod(info.get("tasks").shape[:-1])), 1)
    tasks, off = max(tot["tasks"], 1.0), tot["offloaded"]
    return {
        "tcr": tot["completed"] / tasks,
        "delay_s": tot["delay_sum_s"] / tasks,
        "energy_system_j": tot["energy_j"] / slots,
        "malicious_share": tot["malicious_offloads"] / off if off else 0.0,
    }


class LacnetTask(PettingZooClass):
    """A LACNet scenario as a BenchMARL task: `Experiment(task=LacnetTask("train_baseline",
    n_uav=4), algorithm_config=MasacConfig.get_from_yaml(), …)`.

    Options are `torchrl_env`'s (hardware_seed, team_reward, state_neighbours) and scenario
    overrides (dotted keys with ``__``, or `Scenario` fields). Specs are those of BenchMARL's
    PettingZoo tasks (observation, state, action mask, info, all from the wrapper)."""

    def __init__(self, scenario: str | Scenario = "train_baseline", **options: Any) -> None:
        super().__init__(name="LACNET", config={"scenario": scenario, **options})
        known = {"hardware_seed", "team_reward", "state_neighbours"}
        overrides = {k: v for k, v in options.items() if k not in known}
        sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
        self.scenario = replace(sc, **overrides) if overrides else sc

    def get_env_fun(
        self, num_envs: int, continuous_actions: bool, seed: int | None, device: Any
    ) -> Callable[[], EnvBase]:
        actions = "continuous" if continuous_actions else "discrete"
        config = {k: v for k, v in self.config.items() if k != "scenario"}
        copies = itertools.count()
        base = self.scenario.seed if seed is None else int(seed)

        def build() -> EnvBase:
            ss = np.random.SeedSequence([base, next(copies)])
            episode_seed = int(ss.generate_state(1, np.uint32)[0])
            return torchrl_env(self.scenario, actions, seed=episode_seed, device=device, **config)

        return build

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return True

    def has_state(self) -> bool:
        return True

    def has_render(self, env: EnvBase) -> bool:
        return False

    def max_steps(self, env: EnvBase) -> int:
        return int(self.scenario.sim.slots)

    @staticmethod
    def env_name() -> str:
        return "skyfleet"

    @staticmethod
    def log_info(batch: TensorDictBase) -> dict[str, float]:
        return {f"lacnet/{k}": v for k, v in slot_metrics(batch).items()}


__all__ = ["GROUP", "LacnetTask", "slot_metrics", "torchrl_env"]
