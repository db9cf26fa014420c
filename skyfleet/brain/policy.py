"""Where a trained policy comes from, the learned schemes, and the scheme class that flies them.

A policy argument is one of:
- ``bundled``: the actor a learned scheme ships in the package
  (`skyfleet/brain/bundled/<bundled file>`; `skyfleet eval` and `export` take skychain's);
- an exported actor ``.npz`` (numpy only, no torch);
- a training checkpoint ``.pt`` or a training output directory (its latest checkpoint); these
  are read with torch (imported here lazily) and converted to the numpy runtime in memory.

Whatever the source, acting runs through `export.NumpyActor`, so `skyfleet run --scheme
skychain` needs no torch once the policy is an `.npz`.

An outside policy is any callable ``policy(obs, mask) -> actions`` from the fleet's observations
(N, obs_dim) and target masks (N, K+1) to its actions in one of the env's action modes
(`skyfleet.lacnet.actions`): ``(target, control)`` (hybrid, physical units), ``target``
(discrete) or (N, K+1+4) in [−1, 1] (continuous). `CallableScheme` flies it as a scheme;
`load_callable("module:function")` or ``"path/to/file.py:function"`` finds it (`skyfleet eval
--policy`). Its mode is the one asked for, else its ``actions`` attribute, else hybrid.

`LEARNED` is the table of the learned schemes: each one is the `train_baseline` recipe plus the
`--set` changes that make it that scheme (`skyfleet train --scheme NAME` applies them), whether
it runs with the chain, and the file of its bundled policy (seed 0 of its recipe).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from skyfleet.brain.export import FORMAT, NumpyActor, load_actor
from skyfleet.errors import UsageError

BUNDLED = "skychain_baseline.npz"
CHECKPOINT_GLOB = "ep_*.pt"
TRAIN_RECIPE = "train_baseline"
"""The shipped scenario whose values every learned scheme trains with (docs/brain.md)."""


@dataclass(frozen=True)
class Learned:
    """A learned scheme: the recipe's changes that make it, its chain, its bundled policy."""

    uses_chain: bool
    """Runs (and trains) with the chain: reputations observed, the trust term in the reward
    unless `train_sets` drops it."""
    train_sets: tuple[str, ...]
    """`--set` strings applied over the `train_baseline` recipe to train it."""
    bundled: str | None
    """File name of its bundled policy under `skyfleet/brain/bundled/` (None: none shipped;
    the scheme then needs `--policy`)."""


_NO_CHAIN = ("trust.enabled=false",)
_NO_TRUST_REWARD = ("reward.w_r=0.0",)
_NO_HYBRID = ("brain.discrete_only=true",)

LEARNED: dict[str, Learned] = {
    "skychain": Learned(True, (), BUNDLED),
    "drl-nobc": Learned(False, _NO_CHAIN, "drl-nobc_baseline.npz"),
    # w/o blockchain: the same learner without the chain is DRL-noBC (docs/schemes.md): both
    # fly one policy
    "no-chain": Learned(False, _NO_CHAIN, "drl-nobc_baseline.npz"),
    "no-trust-reward": Learned(True, _NO_TRUST_REWARD, "no-trust-reward_baseline.npz"),
    "no-hybrid": Learned(True, _NO_HYBRID, "no-hybrid_baseline.npz"),
    "bc-madrl": Learned(True, (*_NO_TRUST_REWARD, *_NO_HYBRID), "bc-madrl_baseline.npz"),
    # Lowe et al.'s MADDPG: relaxed Gumbel-Softmax, N critics on N rewards, no TD3 stabilisers
    "maddpg": Learned(
        False,
        (
            *_NO_CHAIN,
            'brain.gumbel_estimator="soft"',
            "brain.share_critic=false",
            "brain.team_reward=0.0",
            "brain.twin_critics=false",
            "brain.target_noise=0.0",
            "brain.policy_delay=1",
        ),
        "maddpg_baseline.npz",
    ),
}


def bundled_path(name: str = BUNDLED) -> Path:
    return Path(str(resources.files("skyfleet") / "brain" / "bundled" / name))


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
        "agent_id": spec.get("agent_id", True),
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


def load_policy(path_or_bundled: str | Path, bundled: str = BUNDLED) -> NumpyActor:
    """The numpy actor behind a policy argument (see the module docstring); "bundled" is the
    file `bundled` under `skyfleet/brain/bundled/`."""
    if str(path_or_bundled) == "bundled":
        p = bundled_path(bundled)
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


def check_shape(
    n_agents: int | None,
    k: int,
    obs_dim: int,
    env: Any,
    source: str,
    trajectory: str | None = None,
) -> None:
    """One-line UsageError naming every dimension where the policy and the scenario differ;
    `n_agents` None: the policy runs on any fleet size (`NumpyActor.fleet_size`);
    `trajectory`: what the policy's horizontal action means (`flight.trajectory`)."""
    have = {
        "aircraft": env.n,
        "neighbour slots": env.k,
        "observation size": env.layout.dim,
        "flight.trajectory": env.scenario.flight.trajectory,
    }
    want = {
        "aircraft": n_agents,
        "neighbour slots": k,
        "observation size": obs_dim,
        "flight.trajectory": trajectory,
    }
    bad = [
        f"{name} {want[name]} (scenario has {have[name]})"
        for name in want
        if want[name] is not None and want[name] != have[name]
    ]
    if bad:
        raise UsageError(f"{source}: policy shape does not match the scenario: {', '.join(bad)}")


def check_actor(actor: NumpyActor, env: Any, source: str) -> None:
    """`check_shape` of a loaded actor against an env: its fleet size (None for an actor
    without agent ids), neighbour slots, observation size and trajectory."""
    check_shape(
        actor.fleet_size,
        actor.n_targets - 1,
        actor.obs_dim,
        env,
        source,
        actor.decoding.trajectory,
    )


class PolicyScheme:
    """A trained actor as a `Scheme`: deterministic μ(o) for every agent, numpy only."""

    needs_policy = True
    acts_on_batches = True

    def __init__(
        self,
        policy: str | Path | NumpyActor = "bundled",
        name: str = "skychain",
        bundled: str = BUNDLED,
    ) -> None:
        self.name = name
        self.source = "actor" if isinstance(policy, NumpyActor) else str(policy)
        self.actor = policy if isinstance(policy, NumpyActor) else load_policy(policy, bundled)
        self.uses_chain = bool(self.actor.meta.get("uses_chain", True))

    def reset(self, env: Any, seed: int) -> None:
        a = self.actor
        check_actor(a, env, self.source)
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


class LearnedScheme(PolicyScheme):
    """A scheme of `LEARNED`, flying its bundled policy or the one given. Its chain is the
    scheme's: a policy trained the other way round (with the chain for a scheme without it,
    or the reverse) is refused in one line."""

    scheme = "skychain"

    def __init__(self, policy: str | Path | NumpyActor = "bundled") -> None:
        spec = LEARNED[self.scheme]
        if spec.bundled is None and str(policy) == "bundled":
            raise UsageError(
                f"scheme {self.scheme!r} has no bundled policy: give one with --policy (train "
                f"it with `skyfleet train --scheme {self.scheme}`)"
            )
        super().__init__(policy, self.scheme, spec.bundled or BUNDLED)
        if self.uses_chain != spec.uses_chain:
            was = "with" if self.uses_chain else "without"
            runs = "with" if spec.uses_chain else "without"
            raise UsageError(
                f"{self.source}: policy was trained {was} the chain; scheme {self.scheme!r} "
                f"runs {runs} it"
            )


def _learned(cls_name: str, name: str, doc: str) -> type[LearnedScheme]:
    """The class of learned scheme `name` (one per entry of `schemes.SCHEMES`)."""
    return type(
        cls_name, (LearnedScheme,), {"scheme": name, "__doc__": doc, "__module__": __name__}
    )


SkyChainScheme = _learned(
    "SkyChainScheme",
    "skychain",
    "SkyChain Intelligence: the hybrid actor trained with the chain observed and rewarded.",
)
DrlNoBcScheme = _learned(
    "DrlNoBcScheme",
    "drl-nobc",
    "DRL-noBC: the same learner and recipe trained and run without the chain.",
)
NoChainScheme = _learned(
    "NoChainScheme",
    "no-chain",
    "Ablation w/o blockchain: skychain's learner without the chain (drl-nobc's policy).",
)
NoTrustRewardScheme = _learned(
    "NoTrustRewardScheme",
    "no-trust-reward",
    "Ablation w/o trust reward: reputations observed, w_R = 0.",
)
NoHybridScheme = _learned(
    "NoHybridScheme",
    "no-hybrid",
    "Ablation w/o hybrid action: the offload head only (hover, P^max, full CPU).",
)
BcMadrlScheme = _learned(
    "BcMadrlScheme",
    "bc-madrl",
    "BC-MADRL: reputations observed, no trust reward, discrete offloading only.",
)
MaddpgScheme = _learned(
    "MaddpgScheme",
    "maddpg",
    "Vanilla MADDPG: relaxed discrete choice, per-agent critics and rewards, no chain.",
)


class CallableScheme:
    """An outside policy (see the module docstring) as a `Scheme`: scored as any other, on the
    scenario's chain (it observes reputations where the scenario has them). A ``reset(seed)``
    method of the callable, if it has one, runs at the start of each episode."""

    needs_policy = False
    uses_chain = True
    acts_on_batches = True

    def __init__(self, policy: Callable, actions: str | None = None, name: str = "") -> None:
        from skyfleet.lacnet.actions import action_mode

        self.name = name or getattr(policy, "__qualname__", type(policy).__name__)
        if not callable(policy):
            raise UsageError(f"{self.name}: not a callable (obs, mask) -> actions")
        self.policy = policy
        self.source = self.name
        try:
            self.mode = action_mode(actions or getattr(policy, "actions", "hybrid"))
        except ValueError as err:
            raise UsageError(f"{self.name}: {err}") from None

    def reset(self, env: Any, seed: int) -> None:
        self._env = env
        start = getattr(self.policy, "reset", None)
        if callable(start):
            start(seed)

    def act(self, obs: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        try:
            target, control = self.mode.from_arrays(self._env, self.policy(obs, mask))
        except (TypeError, ValueError, IndexError) as err:
            raise UsageError(
                f"{self.name}: its {self.mode.name} actions cannot be read ({err})"
            ) from None
        want = np.shape(mask)[:-1]
        if np.shape(target) != want or np.shape(control) != (*want, 4):
            raise UsageError(
                f"{self.name}: {self.mode.name} actions gave targets {np.shape(target)} and "
                f"controls {np.shape(control)}: expected {want} and {(*want, 4)}"
            )
        return target, control


def load_callable(spec: str, actions: str | None = None) -> CallableScheme:
    """``module:function`` (an importable module) or ``path/to/file.py:function`` → the
    `CallableScheme` of that callable; one clear line where it cannot be had."""
    import importlib
    import importlib.util

    where, _, attr = spec.rpartition(":")
    if not where or not attr:
        raise UsageError(f"--policy = {spec!r}: expected module:function or file.py:function")
    if where.endswith(".py") and not Path(where).is_file():
        raise UsageError(f"--policy = {spec!r}: no such file {where}")
    try:
        if where.endswith(".py"):
            found = importlib.util.spec_from_file_location(Path(where).stem, where)
            if found is None or found.loader is None:
                raise ImportError(f"{where} is not a Python module")
            module = importlib.util.module_from_spec(found)
            found.loader.exec_module(module)
        else:
            module = importlib.import_module(where)
    except Exception as err:  # noqa: BLE001 - whatever the user's module raises on import
        raise UsageError(
            f"--policy = {spec!r}: cannot import {where} ({type(err).__name__}: {err})"
        ) from None
    if not hasattr(module, attr):
        raise UsageError(f"--policy = {spec!r}: {where} has no attribute {attr!r}")
    return CallableScheme(getattr(module, attr), actions, name=spec)


def is_callable_spec(policy: str) -> bool:
    """A ``--policy`` value that names a callable (``module:function``), not a file."""
    return ":" in policy and not Path(policy).exists()


def load_scheme_policy(path_or_bundled: str | Path, env: Any = None, name: str | None = None):
    """What `skyfleet run --scheme NAME --policy PATH|bundled` calls: the scheme, shape-checked
    against `env` when given (UsageError in one line otherwise). name None: "skychain" for a
    policy trained with the chain, "drl-nobc" for one trained without."""
    scheme = PolicyScheme(path_or_bundled, name or "skychain")
    if name is None and not scheme.uses_chain:
        scheme.name = "drl-nobc"
    if env is not None:
        a = scheme.actor
        check_actor(a, env, scheme.source)
    return scheme


__all__ = [
    "BUNDLED",
    "LEARNED",
    "TRAIN_RECIPE",
    "BcMadrlScheme",
    "CallableScheme",
    "DrlNoBcScheme",
    "Learned",
    "LearnedScheme",
    "MaddpgScheme",
    "NoChainScheme",
    "NoHybridScheme",
    "NoTrustRewardScheme",
    "PolicyScheme",
    "SkyChainScheme",
    "actor_arrays",
    "bundled_path",
    "check_actor",
    "check_shape",
    "is_callable_spec",
    "load_callable",
    "load_policy",
    "load_scheme_policy",
    "resolve_checkpoint",
]
