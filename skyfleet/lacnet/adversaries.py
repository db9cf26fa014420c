"""Adversaries as node behaviours (paper Sec. III-F).

Byzantine nodes, when acting as providers of offloaded tasks, drop them with p_drop or return a
tampered result with a forged hash with p_tamper; they flood fake task requests (DoS) at their
highest-reputation neighbour, and present forged Sybil identities to their neighbours. Rational
selfish nodes free-ride: they accept offloaded tasks and run them on a minimal CPU share while
staying online. An on-off schedule (on_slots, off_slots) makes either kind alternate between
misbehaving and behaving. Roles are drawn once per episode and choose behaviour by masks, so the
hot path has no per-node branching.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from skyfleet.config import AdversaryConfig

HONEST, BYZANTINE, SELFISH = 0, 1, 2
ROLE_NAMES = {HONEST: "honest", BYZANTINE: "byzantine", SELFISH: "selfish"}


@dataclass(frozen=True)
class ProviderBehaviour:
    """What each provider does with one offloaded job (arrays shaped (J,))."""

    dropped: np.ndarray
    """Job silently discarded: no CPU used, no result."""
    tampered: np.ndarray
    """Wrong result with a forged hash returned at once: no CPU used."""
    cpu_fraction: np.ndarray
    """Share of the committed frequency actually spent (1 for honest work)."""


class Adversaries:
    """Roles of the N aircraft and their Sybil identities."""

    def __init__(
        self,
        cfg: AdversaryConfig,
        n: int,
        n_byzantine: int,
        n_selfish: int,
        rng: np.random.Generator,
    ) -> None:
        self.cfg = cfg
        self.n = n
        role = np.full(n, HONEST, dtype=np.int8)
        chosen = rng.permutation(n)
        role[chosen[:n_byzantine]] = BYZANTINE
        role[chosen[n_byzantine : n_byzantine + n_selfish]] = SELFISH
        self.role = role
        byz = np.flatnonzero(role == BYZANTINE)
        self._byz = byz
        sybil_owner = np.repeat(byz, cfg.sybil_identities)
        self.identity_owner = np.r_[np.arange(n), sybil_owner].astype(np.int64)
        """Physical aircraft behind each identity; identities n.. are forged (Sybil)."""

    @property
    def n_identities(self) -> int:
        return int(self.identity_owner.size)

    @property
    def malicious(self) -> np.ndarray:
        """(N,) True for Byzantine and selfish aircraft."""
        return self.role != HONEST

    def attacking(self, slot: int) -> bool:
        on, off = self.cfg.on_slots, self.cfg.off_slots
        if on == 0 or off == 0:
            return True
        return (slot % (on + off)) < on

    def provider_behaviour(
        self, provider: np.ndarray, slot: int, rng: np.random.Generator
    ) -> ProviderBehaviour:
        """Draw the behaviour of `provider` (physical indices) on one offloaded job each."""
        role = self.role[provider]
        active = self.attacking(slot)
        u = rng.random(provider.size)
        byz = (role == BYZANTINE) & active
        dropped = byz & (u < self.cfg.p_drop)
        tampered = byz & ~dropped & (u < self.cfg.p_drop + self.cfg.p_tamper)
        selfish = (role == SELFISH) & active
        cpu = np.where(selfish, self.cfg.selfish_cpu_fraction, 1.0)
        return ProviderBehaviour(dropped, tampered, cpu)

    def dos_counts(self, slot: int, rng: np.random.Generator) -> np.ndarray:
        """(N,) number of fake requests each aircraft floods this slot."""
        counts = np.zeros(self.n, dtype=np.int64)
        if self.attacking(slot) and self.cfg.dos_tasks_per_slot > 0 and self._byz.size:
            counts[self._byz] = rng.poisson(self.cfg.dos_tasks_per_slot, self._byz.size)
        return counts
