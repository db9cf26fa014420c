"""`no-agentic`: the ablation "w/o Agentic AI" read as a fixed rule with no learning.

Each aircraft sends its batch to the *nearest* neighbour whose observed on-chain reputation is
at least `threshold` (default: the scenario's initial reputation `trust.r_init`, so a provider
is trusted until the chain has marked it down), and computes locally when there is none. The
controls are fixed: hover (the shipped recipe holds the aircraft on station too), P^max and
full CPU. It runs with the chain (``uses_chain = True``): the reputation it filters on is the
chain's. No perception-reasoning-adaptation loop, no learned policy — the chain's trust alone.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from skyfleet.brain.schemes.fixed import _Fixed


class NoAgenticScheme(_Fixed):
    """Nearest neighbour above a reputation threshold, else local; hover, P^max, full CPU."""

    name = "no-agentic"
    uses_chain = True
    acts_on_batches = True

    def __init__(self, threshold: float | None = None) -> None:
        self.threshold = threshold

    def reset(self, env: Any, seed: int) -> None:
        super().reset(env, seed)
        lay = self.layout
        self._ix.update(
            {
                "nb_dx": lay.nbr_index("dx"),
                "nb_dy": lay.nbr_index("dy"),
                "nb_rep": lay.nbr_index("reputation"),
            }
        )
        self._th = env.scenario.trust.r_init if self.threshold is None else self.threshold

    def act(self, obs, mask):
        ix = self._ix  # (…, N, obs_dim): one env's rows or a batched env's
        dist = np.hypot(obs[..., ix["nb_dx"]], obs[..., ix["nb_dy"]]).astype(np.float64)
        ok = (mask[..., 1:] == 1) & (obs[..., ix["nb_rep"]] >= self._th - 1e-6)
        dist = np.where(ok, dist, np.inf)
        best = np.argmin(dist, axis=-1)
        found = np.isfinite(np.take_along_axis(dist, best[..., None], axis=-1)[..., 0])
        target = np.where(found, best + 1, 0)
        return target.astype(np.int64), self._hover
