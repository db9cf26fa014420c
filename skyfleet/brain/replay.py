"""Shared replay buffer D of joint transitions (o, s, mask, a, r, o', s', mask') — numpy only.

Arrays are allocated with `np.zeros`, which the OS backs lazily: a 1e6-transition buffer costs
memory only for the part that has been written.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ReplaySpec:
    capacity: int
    """Transitions kept (oldest overwritten)."""
    n_agents: int
    obs_dim: int
    state_dim: int
    n_targets: int
    """K + 1 discrete targets (slot 0 = compute locally)."""
    n_controls: int = 4


class Replay:
    """Ring buffer; `sample` returns a dict of numpy arrays shaped (B, …)."""

    def __init__(self, spec: ReplaySpec) -> None:
        c, n = spec.capacity, spec.n_agents
        self.spec = spec
        self.obs = np.zeros((c, n, spec.obs_dim), np.float32)
        self.next_obs = np.zeros((c, n, spec.obs_dim), np.float32)
        self.state = np.zeros((c, spec.state_dim), np.float32)
        self.next_state = np.zeros((c, spec.state_dim), np.float32)
        self.mask = np.zeros((c, n, spec.n_targets), np.int8)
        self.next_mask = np.zeros((c, n, spec.n_targets), np.int8)
        self.target = np.zeros((c, n), np.int64)
        self.u = np.zeros((c, n, spec.n_controls), np.float32)
        self.reward = np.zeros((c, n), np.float32)
        self.done = np.zeros(c, np.float32)
        self.size = 0
        self.pos = 0

    def add(self, obs, state, mask, target, u, reward, next_obs, next_state, next_mask, done):
        i = self.pos
        self.obs[i], self.state[i], self.mask[i] = obs, state, mask
        self.target[i], self.u[i], self.reward[i] = target, u, reward
        self.next_obs[i], self.next_state[i], self.next_mask[i] = next_obs, next_state, next_mask
        self.done[i] = float(done)
        self.pos = (i + 1) % self.spec.capacity
        self.size = min(self.size + 1, self.spec.capacity)

    def reward_mean(self) -> float:
        """Mean reward over every agent and stored transition (0 when empty)."""
        return float(self.reward[: self.size].mean()) if self.size else 0.0

    def sample(self, batch_size: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        idx = rng.integers(0, self.size, batch_size)
        return {
            name: getattr(self, name)[idx]
            for name in (
                "obs",
                "state",
                "mask",
                "target",
                "u",
                "reward",
                "next_obs",
                "next_state",
                "next_mask",
                "done",
            )
        }


__all__ = ["Replay", "ReplaySpec"]
