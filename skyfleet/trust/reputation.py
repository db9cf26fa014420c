"""The paper's dual-track reputation (Eqs. 17-19), vectorised over nodes.

Short-term track: R_s <- (1-β_s) R_s + β_s·F on normal feedback, R_s <- R_s − β_s·R_penalty on a
verified malicious act, R_init for a new node. Long-term track: R_l <- (1-β_l) R_l + β_l·F.
Fused: R = λ R_s + (1-λ) R_l. Scores are clipped to [0, 1] (the paper defines R ∈ [0, 1]).

This module is pure numpy and deterministic: the contract executes it identically on every
replica. The simulator's model engines and its batched env rate with the same arithmetic
without the transactions (`skyfleet.lacnet.ratings`, checked against the contract).
"""

from __future__ import annotations

import numpy as np

from skyfleet.config import TrustConfig


class ReputationTable:
    """Dual-track reputation of `n` nodes; `update` applies one batch of feedback events."""

    def __init__(self, n: int, cfg: TrustConfig) -> None:
        self.cfg = cfg
        self.short = np.full(n, cfg.r_init, dtype=np.float64)
        self.long = np.full(n, cfg.r_init, dtype=np.float64)
        self._max: float | None = None
        """max(score), kept while only `update_weighted` changes the tables (None: unknown)."""

    def copy(self) -> ReputationTable:
        """An independent copy (the tracks copied, the frozen config shared)."""
        t = ReputationTable.__new__(ReputationTable)
        t.cfg, t.short, t.long, t._max = self.cfg, self.short.copy(), self.long.copy(), self._max
        return t

    @property
    def score(self) -> np.ndarray:
        """Fused reputation R_j, shape (n,)."""
        lam = self.cfg.fusion_lambda
        return lam * self.short + (1.0 - lam) * self.long

    def max_score(self) -> float:
        """max_j R_j (cached between changes; equal to `score.max()`)."""
        if self._max is None:
            self._max = float(self.score.max())
        return self._max

    def invalidate(self) -> None:
        """The tables were changed from outside: forget the cached maximum."""
        self._max = None

    def reset_node(self, j: int) -> None:
        """A new (or re-admitted) identity starts at R_init on both tracks."""
        self.short[j] = self.cfg.r_init
        self.long[j] = self.cfg.r_init
        self._max = None

    @property
    def n(self) -> int:
        return int(self.short.size)

    def grow(self, n: int) -> None:
        """Add slots up to `n` nodes; new slots start at R_init (a newly admitted identity)."""
        if n > self.short.size:
            pad = np.full(n - self.short.size, self.cfg.r_init)
            self.short = np.r_[self.short, pad]
            self.long = np.r_[self.long, pad]
            self._max = None

    def fused(self, j: int) -> float:
        """R_j alone: the same arithmetic as `score`, for one node."""
        lam = self.cfg.fusion_lambda
        return lam * self.short[j] + (1.0 - lam) * self.long[j]

    def update_weighted(self, j: int, feedback: float, malicious: bool, weight: float) -> None:
        """One event on node `j` whose step is scaled by `weight` ∈ [0, 1] (the submitter's
        credibility): β → weight·β on both tracks and on the penalty. weight = 1 is `update`."""
        w = min(max(float(weight), 0.0), 1.0)
        bs, bl, pen = w * self.cfg.beta_s, w * self.cfg.beta_l, self.cfg.r_penalty
        was = self.fused(j) if self._max is not None else None
        s, l = self.short[j], self.long[j]
        s = s - bs * pen if malicious else (1.0 - bs) * s + bs * feedback
        l = (1.0 - bl) * l + bl * (0.0 if malicious else feedback)
        self.short[j] = min(max(s, 0.0), 1.0)
        self.long[j] = min(max(l, 0.0), 1.0)
        if self._max is not None:  # keep the maximum exact without a pass over all nodes
            now = float(self.fused(j))
            if now >= self._max:
                self._max = now
            elif was == self._max:
                self._max = None  # the top node fell: the next call looks again

    def update(self, provider: np.ndarray, feedback: np.ndarray, malicious: np.ndarray) -> None:
        """Apply feedback events in order.

        provider: (E,) node index of each event; feedback: (E,) in {0, 1}; malicious: (E,) bool,
        True for a verified malicious act (the contract passes a verified commitment lie; a
        tampered result or a drop is an ordinary failure, feedback 0).
        Events for the same node compose sequentially, in the order given.
        """
        provider = np.asarray(provider, dtype=np.int64)
        if provider.size == 0:
            return
        self._max = None
        bs, bl, pen = self.cfg.beta_s, self.cfg.beta_l, self.cfg.r_penalty
        # The update of one node is a sequential recursion (the clip after a penalty makes it
        # non-linear), so events are walked once, in order, as Python scalars — exact, and for
        # the tens of events of a slot faster than vectorised rounds over tiny arrays.
        short = self.short
        long_ = self.long
        for j, f, m in zip(
            provider.tolist(),
            np.asarray(feedback, dtype=np.float64).tolist(),
            np.asarray(malicious, dtype=bool).tolist(),
            strict=True,
        ):
            s = short[j]
            s = s - bs * pen if m else (1.0 - bs) * s + bs * f
            short[j] = 0.0 if s < 0.0 else (1.0 if s > 1.0 else s)
            long_[j] = (1.0 - bl) * long_[j] + bl * (0.0 if m else f)
