"""skyfleet: autonomy stack for swarms of low-altitude aircraft that share computing.

`skyfleet.make_env(name_or_path, seed=..., actions=..., **overrides)` builds the LACNet PettingZoo
env (actions "hybrid", "discrete" or "continuous": docs/brain.md, "Bring your own learner");
`skyfleet.make_vec_env(name_or_path, num_envs=E, seed=..., **overrides)` steps E of its episodes
as (E, N, …) arrays in one call (without the chain).
"""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0"


def make_env(
    name_or_path: str = "baseline",
    seed: int | None = None,
    actions: str = "hybrid",
    team_reward: float = 0.0,
    hardware_seed: int | None = None,
    state_neighbours: bool = False,
    **overrides: Any,
) -> Any:
    """The LACNet `ParallelEnv` of a shipped scenario or a TOML file.

    `seed` fixes the hardware (unless `hardware_seed` is given) and the stream of unseeded
    resets; `reset(seed=s)` fixes an episode. `actions`: "hybrid" (Dict of the target and the
    physical control), "discrete" (Discrete(K + 1), station held) or "continuous" (Box(−1, 1)
    of K + 1 target scores and four controls); `team_reward` C mixes (1 − C)·r_i + C·mean r;
    `state_neighbours` adds the agents' neighbour slots to `state()` (`lacnet.env.LacnetEnv`).
    Overrides use dotted keys with ``__`` for the dot, e.g. ``tasks__arrival_rate=0.9``, or
    top-level keys such as ``n_uav=10``.
    """
    from skyfleet.lacnet.env import make_env as _make_env

    return _make_env(
        name_or_path,
        seed=seed,
        actions=actions,
        team_reward=team_reward,
        hardware_seed=hardware_seed,
        state_neighbours=state_neighbours,
        **overrides,
    )


def make_vec_env(
    name_or_path: str = "baseline",
    num_envs: int = 8,
    seed: int | None = None,
    rng: str = "exact",
    actions: str = "hybrid",
    **overrides: Any,
) -> Any:
    """E LACNet episodes stepped as (E, N, …) arrays (`skyfleet.lacnet.vec.VecLacnetEnv`).

    Without the chain (``trust.enabled`` is set to false). ``rng="exact"``: env e is identical
    to ``make_env(name_or_path, seed=seed + e)`` reset with episode ``seed + e``;
    ``rng="batched"``: one random stream for the batch, statistically indistinguishable.
    `actions` as for `make_env`, each agent's action with a leading env axis. Overrides as for
    `make_env`.
    """
    from skyfleet.lacnet.vec import make_vec_env as _make_vec_env

    return _make_vec_env(
        name_or_path, num_envs=num_envs, seed=seed, rng=rng, actions=actions, **overrides
    )
