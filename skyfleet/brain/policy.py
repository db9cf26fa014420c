"""Where a trained policy comes from, and the scheme that flies it.

A policy argument is one of:
- ``bundled``: the actor shipped in the package (`skyfleet/brain/bundled/skychain_baseline.npz`);
- an exported actor ``.npz`` (numpy only, no torch);
- a training checkpoint ``.pt`` or a training output directory (its latest checkpoint); these
  are read with torch (imported here lazily) and converted to the numpy runtime in memory.

Whatever the source, acting runs through `export.NumpyActor`, so `skyfleet run --scheme
skychain` needs no torch once the policy is an `.npz`.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from skyfleet.brain.export import FORMAT, NumpyActor, load_actor
from skyfleet.errors import UsageError

BUNDLED = "skychain_baseline.npz"
CHECKPOINT_GLOB = "ep_*.pt"


def bundled_path() -> Path:
    return Path(str(resources.files("skyfleet") / "brain" / "bundled" / BUNDLED))


def resolve_checkpoint(path: str | Path) -> Path:
    """A training directory → its latest checkpoint; a file → itself. UsageError if none."""
    p = Path(path)
    if p.is_dir():
        found = sorted((p / "checkpoints").glob(CHECKPOINT_GLOB)) or sorted(p.glob(CHECKPOINT_GLOB))
        if not found:
            raise UsageError(
                f"{p}: no checkpoint (checkpoints/{CHECKPOINT_GLOB}) in this directory"
            )
        return found[-1]
    if not p.is_file():
        raise UsageError(f"{p}: no such policy file or directory")
    return p


def actor_arrays(ckpt: dict) -> tuple[dict[str, np.ndarray], dict]:
    """Actor weights of a loaded checkpoint as numpy arrays + the runtime's meta."""
    spec = ckpt["learner"]["spec"]
    arrays = {
        k: v.detach().cpu().numpy()
        for k, v in ckpt["learner"]["actor"].items()
        if k != "slot_index"  # a buffer, carried in meta
    }
    meta = {
        "format": FORMAT,
        "n_agents": spec["n_agents"],
        "obs_dim": spec["obs_dim"],
        "n_targets": spec["n_targets"],
        "n_controls": spec["n_controls"],
        "share_actor": spec["share_actor"],
        "discrete_only": spec["discrete_only"],
        "hover": spec.get("hover", False),
        "slot_index": spec.get("slot_index") if spec.get("slot_actor") else None,
        "zero_features": list(spec["zero_features"]),
        "hidden": list(spec["hidden"]),
        "decoding": ckpt["decoding"],
        "scenario": ckpt.get("scenario_name"),
        "uses_chain": ckpt.get("uses_chain", True),
        "episode": ckpt.get("episode"),
        "train_config": ckpt.get("train_config"),
    }
    return arrays, meta


def read_checkpoint(path: Path) -> dict:
    import torch  # lazy: only training checkpoints need it

    try:
        return torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # noqa: BLE001 - any unreadable file is the user's input
        raise UsageError(f"{path}: not a skyfleet checkpoint ({type(err).__name__})") from None


def load_policy(path_or_bundled: str | Path) -> NumpyActor:
    """The numpy actor behind a policy argument (see the module docstring)."""
    if str(path_or_bundled) == "bundled":
        p = bundled_path()
        if not p.is_file():
            raise UsageError(f"no bundled policy in this install ({p})")
        return load_actor(p)
    p = Path(path_or_bundled)
    if p.is_file() and p.suffix == ".npz":
        try:
            return load_actor(p)
        except (ValueError, KeyError, OSError) as err:
            raise UsageError(f"{p}: not a skyfleet actor file ({err})") from None
    ckpt_path = resolve_checkpoint(p)
    ckpt = read_checkpoint(ckpt_path)
    if not isinstance(ckpt, dict) or "learner" not in ckpt:
        raise UsageError(f"{ckpt_path}: not a skyfleet checkpoint (no learner state)")
    arrays, meta = actor_arrays(ckpt)
    return NumpyActor(arrays, meta)


def check_shape(n_agents: int, k: int, obs_dim: int, env: Any, source: str) -> None:
    """One-line UsageError naming every dimension where the policy and the scenario differ."""
    have = {"aircraft": env.n, "neighbour slots": env.k, "observation size": env.layout.dim}
    want = {"aircraft": n_agents, "neighbour slots": k, "observation size": obs_dim}
    bad = [
        f"{name} {want[name]} (scenario has {have[name]})"
        for name in want
        if want[name] != have[name]
    ]
    if bad:
        raise UsageError(f"{source}: policy shape does not match the scenario: {', '.join(bad)}")


class PolicyScheme:
    """A trained actor as a `Scheme`: deterministic μ(o) for every agent, numpy only."""

    needs_policy = True

    def __init__(self, policy: str | Path | NumpyActor = "bundled", name: str = "skychain") -> None:
        self.name = name
        self.source = "actor" if isinstance(policy, NumpyActor) else str(policy)
        self.actor = policy if isinstance(policy, NumpyActor) else load_policy(policy)
        self.uses_chain = bool(self.actor.meta.get("uses_chain", True))

    def reset(self, env: Any, seed: int) -> None:
        a = self.actor
        check_shape(a.n_agents, a.n_targets - 1, a.obs_dim, env, self.source)
        self._agents = np.arange(env.n)

    def act(self, obs: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, obs_dim) of one env, or (E, N, obs_dim) of a batched env in one forward pass
        (the rows are independent: each row gets what it would get alone)."""
        if np.ndim(obs) == 3:
            e, n, d = np.shape(obs)
            agents = np.tile(self._agents, e)
            t, c = self.actor.act_batch(
                np.reshape(obs, (e * n, d)), np.reshape(mask, (e * n, -1)), agents
            )
            return t.reshape(e, n), c.reshape(e, n, -1)
        return self.actor.act_batch(obs, mask, self._agents)


class SkyChainScheme(PolicyScheme):
    """SkyChain Intelligence: the hybrid MADDPG actor trained with the chain (default: bundled)."""

    def __init__(self, policy: str | Path | NumpyActor = "bundled") -> None:
        super().__init__(policy, "skychain")


class DrlNoBcScheme(PolicyScheme):
    """DRL-noBC: the same learner trained and run without the chain (needs --policy)."""

    uses_chain = False

    def __init__(self, policy: str | Path | NumpyActor | None = None) -> None:
        if policy is None:
            raise UsageError(
                "--scheme drl-nobc needs --policy PATH (a policy trained with --no-chain)"
            )
        super().__init__(policy, "drl-nobc")


def load_scheme_policy(path_or_bundled: str | Path, env: Any = None, name: str | None = None):
    """What `skyfleet run --scheme NAME --policy PATH|bundled` calls: the scheme, shape-checked
    against `env` when given (UsageError in one line otherwise). name None: "skychain" for a
    policy trained with the chain, "drl-nobc" for one trained without."""
    scheme = PolicyScheme(path_or_bundled, name or "skychain")
    if name is None and not scheme.uses_chain:
        scheme.name = "drl-nobc"
    if env is not None:
        a = scheme.actor
        check_shape(a.n_agents, a.n_targets - 1, a.obs_dim, env, scheme.source)
    return scheme


__all__ = [
    "BUNDLED",
    "DrlNoBcScheme",
    "PolicyScheme",
    "SkyChainScheme",
    "actor_arrays",
    "bundled_path",
    "check_shape",
    "load_policy",
    "load_scheme_policy",
    "resolve_checkpoint",
]
