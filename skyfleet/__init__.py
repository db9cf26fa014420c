"""skyfleet: autonomy stack for swarms of low-altitude aircraft that share computing.

`skyfleet.make_env(name_or_path, seed=..., **overrides)` builds the LACNet PettingZoo env;
`skyfleet.make_vec_env(name_or_path, num_envs=E, seed=..., **overrides)` steps E of its episodes
as (E, N, …) arrays in one call (without the chain).
"""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0"


def make_env(name_or_path: str = "baseline", seed: int | None = None, **overrides: Any) -> Any:
    """The LACNet `ParallelEnv` of a shipped scenario or a TOML file.

    Overrides use dotted keys with ``__`` for the dot, e.g. ``tasks__arrival_rate=0.9``, or
    top-level keys such as ``n_uav=10``.
    """
    from skyfleet.lacnet.env import make_env as _make_env

    return _make_env(name_or_path, seed=seed, **overrides)


def make_vec_env(
    name_or_path: str = "baseline",
    num_envs: int = 8,
    seed: int | None = None,
    rng: str = "exact",
    **overrides: Any,
) -> Any:
    """E LACNet episodes stepped as (E, N, …) arrays (`skyfleet.lacnet.vec.VecLacnetEnv`).

    Without the chain (``trust.enabled`` is set to false). ``rng="exact"``: env e is identical
    to ``make_env(name_or_path, seed=seed + e)`` reset with episode ``seed + e``;
    ``rng="batched"``: one random stream for the batch, statistically indistinguishable.
    Overrides as for `make_env`.
    """
    from skyfleet.lacnet.vec import make_vec_env as _make_vec_env

    return _make_vec_env(name_or_path, num_envs=num_envs, seed=seed, rng=rng, **overrides)
