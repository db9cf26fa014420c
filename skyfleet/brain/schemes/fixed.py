"""Non-learning schemes: `random`, `local` (never offload) and `greedy` (lowest predicted latency).

They decode the observation through the env's `ObsLayout` and `Scales`, so they use only what
the agent observes. Non-moving schemes hover (v = 0) at full transmit power and full CPU.

Each acts on one env's (N, obs_dim) observations or on a batched env's (E, N, obs_dim) ones
(`skyfleet.lacnet.vec`) in one call, giving row for row what it gives each env alone; the random
scheme keeps one stream per env (seeds seed … seed + E − 1), as E single schemes would.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from skyfleet.jit import compiled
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
        rows = math.prod(obs.shape[:-1])
        target = np.empty(rows, dtype=np.int64)
        f32 = np.float32  # the observation's type: numpy scales float32 by a Python float in it
        greedy_targets(
            obs.reshape(rows, -1), mask.reshape(rows, -1), ix["bits"], ix["cycles"],
            ix["backlog"], ix["cpu"], ix["nb_rate"], ix["nb_backlog"], ix["nb_cpu"],
            f32(s.bits), f32(s.cycles), f32(s.time_s), f32(s.cpu_hz), f32(s.rate_bps), target,
        )  # fmt: skip
        return target.reshape(obs.shape[:-1]), self._hover


def _quotient(x: np.float32, d: np.float32) -> np.float32:
    """x / d as IEEE-754 divides (and numpy under `errstate(divide="ignore")`): ±inf for a
    nonzero x over a zero d, NaN for 0 / 0 (numba's compiled division would raise instead)."""
    if d != 0.0:
        return x / d
    if x != x or x == 0.0:
        return np.float32(np.nan)
    neg = (x < 0.0) != (math.copysign(1.0, d) < 0.0)
    return np.float32(-np.inf) if neg else np.float32(np.inf)


def _greedy_targets(
    obs: np.ndarray,
    mask: np.ndarray,
    i_bits: int,
    i_cycles: int,
    i_backlog: int,
    i_cpu: int,
    nb_rate: np.ndarray,
    nb_backlog: np.ndarray,
    nb_cpu: np.ndarray,
    s_bits: np.float32,
    s_cycles: np.float32,
    s_time: np.float32,
    s_cpu: np.float32,
    s_rate: np.float32,
    target: np.ndarray,
) -> None:
    """`GreedyScheme.act` of the rows of `obs` (R, obs_dim) float32 and `mask` (R, K+1) into
    `target` (R,): each slot's predicted latency in float32, in the order numpy evaluates it
    (local: backlog + cycles / f^max; neighbour: tx + max(backlog − tx, 0) + cycles / f^max
    with tx = bits / rate; NaN propagates through the maximum, a tie keeps its second
    operand), a masked or NaN prediction +inf, and the first slot of the least (argmin)."""
    inf = np.float32(np.inf)
    zero = np.float32(0.0)
    for r in range(obs.shape[0]):
        bits = obs[r, i_bits] * s_bits
        cycles = obs[r, i_cycles] * s_cycles
        own = obs[r, i_backlog] * s_time + _quotient(cycles, obs[r, i_cpu] * s_cpu)
        best = own if mask[r, 0] == 1 and own == own else inf
        pick = 0
        for j in range(nb_rate.shape[0]):
            tx = _quotient(bits, obs[r, nb_rate[j]] * s_rate)
            wait = obs[r, nb_backlog[j]] * s_time - tx
            wait = wait if wait != wait or wait > zero else zero
            t_nb = tx + wait + _quotient(cycles, obs[r, nb_cpu[j]] * s_cpu)
            pred = t_nb if mask[r, j + 1] == 1 and t_nb == t_nb else inf
            if pred < best:
                best, pick = pred, j + 1
        target[r] = pick


_quotient = compiled(_quotient)
greedy_targets = compiled(_greedy_targets)
"""`_greedy_targets` compiled (numba), or the Python loop itself where `SKYFLEET_JIT=0`."""
