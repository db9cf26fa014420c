"""The env's action modes: one table entry per form an agent's action may take (`ACTION_MODES`).

Every mode declares one gymnasium space per agent and decodes the agents' actions into the slot's
arrays, target (…, N) in 0..K and control (…, N, 4) in physical units (`lacnet.controls`),
with a leading env axis for the batched env (`vec.VecLacnetEnv`): `decode` from the PettingZoo
dict of the agents' actions, `from_arrays` from the fleet's actions as arrays — what an outside
policy returns for `skyfleet eval` (`brain.policy.CallableScheme`):

- ``"hybrid"`` (the default): ``Dict(target=Discrete(K + 1), control=Box(low_i, high_i))`` in
  physical units, per aircraft bounds (`slot.control_bounds`). A missing ``"control"`` holds
  station. The mask in ``infos[agent]["action_mask"]`` is ``{"target": int8 (K+1,), "control":
  None}``, the form the Dict space's ``sample(mask=…)`` takes.
- ``"discrete"``: ``Discrete(K + 1)``, the target only; the control is fixed as the fixed
  schemes fix it (`controls.hold_station`: no motion, full power, full CPU). The mask is an int8
  array (K+1,) in ``infos[agent]["action_mask"]`` (what TorchRL's `PettingZooWrapper` and
  BenchMARL read).
- ``"continuous"``: ``Box(−1, 1, (K + 1 + 4,))``: K + 1 target scores, the masked argmax of which
  is the target (ties: the lowest slot, 0 = compute locally), then u ∈ [−1, 1]^4 decoded by
  `controls.decode_controls`, the function the numpy actor runs. The target mask is an int8
  array (K+1,) in ``infos[agent]["target_mask"]`` (not ``action_mask``: it does not mask the
  Box, and wrappers read ``action_mask`` as the mask of the whole action).

A target that is masked or out of range is computed locally and counted (``invalid_actions``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from skyfleet.lacnet.controls import ControlDecoding, decode_controls, hold_station

if TYPE_CHECKING:
    from gymnasium import spaces


def _spaces():
    """gymnasium's spaces, imported when a space is asked for: the batched env, which declares
    none, and the numpy runtime never load gymnasium."""
    from gymnasium import spaces

    return spaces


class ActionEnv(Protocol):
    """What a mode reads off the env: sizes, bounds, and the current slot's arrays."""

    n: int
    k: int
    possible_agents: list[str]

    @property
    def control_low(self) -> np.ndarray: ...
    @property
    def control_high(self) -> np.ndarray: ...
    @property
    def observations(self) -> np.ndarray: ...
    @property
    def action_mask(self) -> np.ndarray: ...


def _stack(
    env: ActionEnv, actions: Mapping[str, Any], get: Any, tail: tuple[int, ...], fill: Any
) -> np.ndarray:
    """The agents' `get(action)` as one array (…, N, *tail), (E, N, …) for a batched env
    (`num_envs`), each agent's entry (E, *tail); `fill` (…, N, *tail) where an agent did not
    act or `get` gives None."""
    lead = (env.num_envs,) if hasattr(env, "num_envs") else ()
    out = np.array(fill, dtype=np.float64)
    for i, a in enumerate(env.possible_agents):
        value = get(actions[a]) if a in actions else None
        if value is not None:
            out[..., i, :] = np.asarray(value, dtype=np.float64).reshape(*lead, *tail)
    return out


@dataclass(frozen=True)
class HybridActions:
    """Target and control in physical units (the env's native form)."""

    name: str = "hybrid"
    mask_key: str = "action_mask"

    def space(self, env: ActionEnv, i: int) -> spaces.Space:
        spaces = _spaces()
        low = env.control_low[i].astype(np.float32)
        high = env.control_high[i].astype(np.float32)
        return spaces.Dict({"target": spaces.Discrete(env.k + 1), "control": spaces.Box(low, high)})

    def decode(self, env: ActionEnv, actions: Mapping[str, Any]):
        zero = np.zeros((*np.shape(env.action_mask)[:-1], 1))
        target = _stack(env, actions, lambda a: a["target"], (1,), zero)[..., 0]
        hold = hold_station(env.control_high)
        control = _stack(env, actions, lambda a: a.get("control"), (4,), hold)
        return self.from_arrays(env, (target, control))

    def from_arrays(self, env: ActionEnv, actions: Any):
        """`actions`: (target (…, N), control (…, N, 4) physical)."""
        target, control = actions
        return np.asarray(target, dtype=np.int64), np.asarray(control, dtype=np.float64)

    def mask(self, row: np.ndarray) -> Any:
        return {"target": row, "control": None}


@dataclass(frozen=True)
class DiscreteActions:
    """The target only; the control holds station at full power and CPU."""

    name: str = "discrete"
    mask_key: str = "action_mask"

    def space(self, env: ActionEnv, i: int) -> spaces.Space:
        return _spaces().Discrete(env.k + 1)

    def decode(self, env: ActionEnv, actions: Mapping[str, Any]):
        zero = np.zeros((*np.shape(env.action_mask)[:-1], 1))
        return self.from_arrays(env, _stack(env, actions, lambda a: a, (1,), zero)[..., 0])

    def from_arrays(self, env: ActionEnv, actions: Any):
        """`actions`: target (…, N)."""
        return np.asarray(actions, dtype=np.int64), hold_station(env.control_high)

    def mask(self, row: np.ndarray) -> Any:
        return row


@dataclass(frozen=True)
class ContinuousActions:
    """K + 1 target scores and u ∈ [−1, 1]^4, all in one Box(−1, 1)."""

    name: str = "continuous"
    mask_key: str = "target_mask"

    def space(self, env: ActionEnv, i: int) -> spaces.Space:
        return _spaces().Box(-1.0, 1.0, (env.k + 1 + 4,), np.float32)

    def decode(self, env: ActionEnv, actions: Mapping[str, Any]):
        *lead, k1 = np.shape(env.action_mask)
        zero = np.zeros((*lead, k1 + 4))
        return self.from_arrays(env, _stack(env, actions, lambda a: a, (k1 + 4,), zero))

    def from_arrays(self, env: ActionEnv, actions: Any):
        """`actions`: (…, N, K + 1 + 4) in [−1, 1], decoded against the current slot."""
        *lead, k1 = np.shape(env.action_mask)
        want = (*lead, k1 + 4)
        if np.shape(actions) != want:
            raise ValueError(f"shape {np.shape(actions)}: expected {want}")
        dec = ControlDecoding.from_env(env)
        return decode_continuous(actions, env.observations, env.action_mask, dec)

    def mask(self, row: np.ndarray) -> Any:
        return row


def decode_continuous(
    a: np.ndarray, obs: np.ndarray, mask: np.ndarray, dec: ControlDecoding
) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-mode actions (…, K+1+4) → target (…,), control (…, 4) physical: the masked
    argmax of the K + 1 scores, and `decode_controls` of the last four (clipped to [−1, 1])."""
    a = np.asarray(a, dtype=np.float64)
    k1 = np.shape(mask)[-1]
    scores = np.where(np.asarray(mask) == 1, a[..., :k1], -np.inf)
    return np.argmax(scores, axis=-1).astype(np.int64), decode_controls(a[..., k1:], obs, dec)


ACTION_MODES = {m.name: m for m in (HybridActions(), DiscreteActions(), ContinuousActions())}
"""name → mode: the values of the env's ``actions=`` option."""


def action_mode(name: str):
    """The mode called `name`, or a ValueError naming the choices."""
    if name not in ACTION_MODES:
        raise ValueError(f"actions = {name!r}: expected one of {', '.join(ACTION_MODES)}")
    return ACTION_MODES[name]


__all__ = [
    "ACTION_MODES",
    "ContinuousActions",
    "DiscreteActions",
    "HybridActions",
    "action_mode",
    "decode_continuous",
]
