"""Non-learning schemes: `random`, `local` (never offload) and `greedy` (lowest predicted latency).

They decode the observation through the env's `ObsLayout` and `Scales`, so they use only what
the agent observes. Non-moving schemes hover (v = 0) at full transmit power and full CPU.
"""

from __future__ import annotations

from typing import Any

import numpy as np


class _Fixed:
    uses_chain = False
    needs_policy = False

    def reset(self, env: Any, seed: int) -> None:
        self.layout = env.layout
        self.scales = env.scales
        self.low = env.control_low
        self.high = env.control_high
        self.rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5C4E]))
        lay = self.layout
        self._ix = {
            "bits": lay.batch_index("bits"),
            "cycles": lay.batch_index("cycles"),
            "backlog": lay.own_index("backlog"),
            "cpu": lay.own_index("cpu_max"),
            "nb_rate": lay.nbr_index("rate"),
            "nb_backlog": lay.nbr_index("backlog"),
            "nb_cpu": lay.nbr_index("cpu_max"),
        }
        self._hover = self._hover_full()

    def _hover_full(self) -> np.ndarray:
        c = self.high.copy()
        c[:, 0:2] = 0.0
        return c


class LocalScheme(_Fixed):
    """Every aircraft computes its own tasks."""

    name = "local"

    def act(self, obs, mask):
        return np.zeros(obs.shape[0], dtype=np.int64), self._hover


class RandomScheme(_Fixed):
    """Uniformly random available target and uniformly random controls."""

    name = "random"

    def act(self, obs, mask):
        u = self.rng.random(mask.shape) * mask
        target = np.argmax(u, axis=1)
        control = self.rng.uniform(self.low, self.high)
        return target, control


class GreedyScheme(_Fixed):
    """Target with the lowest predicted completion latency of the slot's batch, from the
    observation: local = own backlog + cycles / f^max; neighbour j = bits / R_ij + remaining
    backlog of j + cycles / f_j^max. Trust-agnostic."""

    name = "greedy"

    def act(self, obs, mask):
        ix, s = self._ix, self.scales
        bits = obs[:, ix["bits"]] * s.bits
        cycles = obs[:, ix["cycles"]] * s.cycles
        own_backlog = obs[:, ix["backlog"]] * s.time_s
        own_cpu = obs[:, ix["cpu"]] * s.cpu_hz
        rate = obs[:, ix["nb_rate"]] * s.rate_bps
        nb_backlog = obs[:, ix["nb_backlog"]] * s.time_s
        nb_cpu = obs[:, ix["nb_cpu"]] * s.cpu_hz
        with np.errstate(divide="ignore", invalid="ignore"):
            tx = bits[:, None] / rate
            t_nb = tx + np.maximum(nb_backlog - tx, 0.0) + cycles[:, None] / nb_cpu
        t_local = own_backlog + cycles / own_cpu
        pred = np.column_stack([t_local, t_nb])
        pred = np.where(mask == 1, pred, np.inf)
        pred = np.where(np.isnan(pred), np.inf, pred)
        return np.argmin(pred, axis=1), self._hover
