"""Non-learning schemes: `random`, `local` (never offload) and `greedy` (lowest predicted latency).

They decode the observation through the env's `ObsLayout` and `Scales`, so they use only what
the agent observes. Non-moving schemes hover (v = 0) at full transmit power and full CPU.

Each acts on one env's (N, obs_dim) observations or on a batched env's (E, N, obs_dim) ones
(`skyfleet.lacnet.vec`) in one call, giving row for row what it gives each env alone; the random
scheme keeps one stream per env (seeds seed … seed + E − 1), as E single schemes would.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from skyfleet.lacnet.controls import hold_station


class _Fixed:
    uses_chain = False
    needs_policy = False
    acts_on_batches = False
    """`act` takes a batched env's (E, N, …) arrays and its actions for env e are those it
    would take on env e alone (a scheme with per-episode state or `stats` does not)."""

    def reset(self, env: Any, seed: int) -> None:
        self.layout = env.layout
        self.scales = env.scales
        self.low = env.control_low
        self.high = env.control_high
        self.num_envs = getattr(env, "num_envs", None)
        """E for a batched env (one stream per env), None for a single env."""
        seeds = (
            [int(seed)] if self.num_envs is None else [int(seed) + i for i in range(self.num_envs)]
        )
        self.rngs = [np.random.default_rng(np.random.SeedSequence([s, 0x5C4E])) for s in seeds]
        self.rng = self.rngs[0]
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
        self._hover = hold_station(self.high)


class LocalScheme(_Fixed):
    """Every aircraft computes its own tasks."""

    name = "local"
    acts_on_batches = True

    def act(self, obs, mask):
        return np.zeros(obs.shape[:-1], dtype=np.int64), self._hover


class RandomScheme(_Fixed):
    """Uniformly random available target and uniformly random controls."""

    name = "random"
    acts_on_batches = True

    def act(self, obs, mask):
        if self.num_envs is None:
            return self._act_one(self.rng, mask, self.low, self.high)
        acts = [
            self._act_one(g, mask[i], self.low[i], self.high[i]) for i, g in enumerate(self.rngs)
        ]
        return np.stack([a[0] for a in acts]), np.stack([a[1] for a in acts])

    @staticmethod
    def _act_one(rng, mask, low, high):
        u = rng.random(mask.shape) * mask
        target = np.argmax(u, axis=1)
        control = rng.uniform(low, high)
        return target, control


class GreedyScheme(_Fixed):
    """Target with the lowest predicted completion latency of the slot's batch, from the
    observation: local = own backlog + cycles / f^max; neighbour j = bits / R_ij + remaining
    backlog of j + cycles / f_j^max. Trust-agnostic."""

    name = "greedy"
    acts_on_batches = True

    def act(self, obs, mask):
        ix, s = self._ix, self.scales
        bits = obs[..., ix["bits"]] * s.bits
        cycles = obs[..., ix["cycles"]] * s.cycles
        own_backlog = obs[..., ix["backlog"]] * s.time_s
        own_cpu = obs[..., ix["cpu"]] * s.cpu_hz
        rate = obs[..., ix["nb_rate"]] * s.rate_bps
        nb_backlog = obs[..., ix["nb_backlog"]] * s.time_s
        nb_cpu = obs[..., ix["nb_cpu"]] * s.cpu_hz
        with np.errstate(divide="ignore", invalid="ignore"):
            tx = bits[..., None] / rate
            t_nb = tx + np.maximum(nb_backlog - tx, 0.0) + cycles[..., None] / nb_cpu
        t_local = own_backlog + cycles / own_cpu
        pred = np.concatenate([t_local[..., None], t_nb], axis=-1)
        pred = np.where(mask == 1, pred, np.inf)
        pred = np.where(np.isnan(pred), np.inf, pred)
        return np.argmin(pred, axis=-1), self._hover
