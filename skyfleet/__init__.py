"""skyfleet: autonomy stack for swarms of low-altitude aircraft that share computing.

`skyfleet.make_env(name_or_path, seed=..., **overrides)` builds the LACNet PettingZoo env.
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
