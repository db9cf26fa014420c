"""Offloading schemes: a table from name to class, each with capability flags.

A scheme sees only what an agent sees — the (N, obs_dim) observations, the (N, K+1) action
mask and the env's declared layout, scales and action bounds — and returns a hybrid action per
agent: target (N,) in 0..K (0 = compute locally) and control (N, 4) = [v_x, v_y, P_tx, f_alloc].
A scheme that learns from its agents' own experience also has `learn(outcomes)`, which the
episode loop calls after every slot with what the requesters learned about their own tasks
(`skyfleet.lacnet.outcomes`).
"""

from __future__ import annotations

import importlib
from typing import Any, Protocol

import numpy as np


class Scheme(Protocol):
    name: str
    uses_chain: bool
    """True if the scheme is meant to run with the chain (reputation observed)."""
    needs_policy: bool
    """True if the scheme needs trained weights (``--policy``)."""
    acts_on_batches: bool
    """True if `act` takes a batched env's (E, N, …) arrays, acting on env e as on it alone
    (the experiments then run its seeds as one `VecLacnetEnv`)."""

    def reset(self, env: Any, seed: int) -> None: ...

    def act(self, obs: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


def scheme_stats(scheme: Any) -> dict[str, Any] | None:
    """What a scheme reports about its own decisions over the episode (e.g. `gto`'s games that
    hit the round cap), or None for a scheme that reports nothing."""
    stats = getattr(scheme, "stats", None)
    return stats() if callable(stats) else None


SCHEMES: dict[str, str] = {
    "random": "skyfleet.brain.schemes.fixed:RandomScheme",
    "local": "skyfleet.brain.schemes.fixed:LocalScheme",
    "greedy": "skyfleet.brain.schemes.fixed:GreedyScheme",
    "gto": "skyfleet.brain.schemes.gto:GtoScheme",
    "flao": "skyfleet.brain.schemes.flao:FlaoScheme",
    "no-agentic": "skyfleet.brain.schemes.no_agentic:NoAgenticScheme",
    # trained actors (numpy runtime), each with a bundled policy; `--policy` picks others.
    # What each one trains with is `skyfleet.brain.policy.LEARNED`.
    "skychain": "skyfleet.brain.policy:SkyChainScheme",
    "drl-nobc": "skyfleet.brain.policy:DrlNoBcScheme",
    "bc-madrl": "skyfleet.brain.policy:BcMadrlScheme",
    "maddpg": "skyfleet.brain.policy:MaddpgScheme",
    "no-chain": "skyfleet.brain.policy:NoChainScheme",
    "no-trust-reward": "skyfleet.brain.policy:NoTrustRewardScheme",
    "no-hybrid": "skyfleet.brain.policy:NoHybridScheme",
}


def scheme_names() -> list[str]:
    return list(SCHEMES)


def scheme_class(name: str) -> type:
    """The class behind a scheme name (imported; KeyError if unknown)."""
    module, cls = SCHEMES[name].split(":")
    return getattr(importlib.import_module(module), cls)


def make_scheme(name: str, **kwargs: Any) -> Scheme:
    """Instantiate a scheme by name; KeyError if unknown."""
    module, cls = SCHEMES[name].split(":")
    return getattr(importlib.import_module(module), cls)(**kwargs)
