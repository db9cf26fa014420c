"""What the simulator needs from the trust layer, and the two models of it shipped here.

The env calls a `ChainModel` for three things: (1) per offloaded task, the latency and energy
that recording it on chain adds (T_BC, E_BC); (2) feedback transactions, which change
reputation only once they take effect (committed, when a chain runs); (3) admission: whether
forged (Sybil) identities are let in.

`NoChain` is the DRL-noBC / w/o-blockchain setting: no overhead, no admission control, and the
reputation is still computed from the same feedback — immediately, off chain — so that the
metrics can score trust-agnostic schemes; the agents do not observe it.

`ClosedFormChain` charges the paper's analytical overhead (Eqs. 15-16) and applies feedback at
the first block boundary after submission. The trust-layer issue replaces it with SS-PBFT
replicas whose T_BC and E_BC are measured from the messages they send; this model then serves as
the cross-check.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from skyfleet.comms import channel
from skyfleet.config import CommsConfig, TrustConfig
from skyfleet.trust.reputation import ReputationTable


class ChainModel(Protocol):
    enabled: bool
    admits_sybils: bool
    reputation: ReputationTable

    def task_overhead(
        self, snr_mean_lin: np.ndarray, p_tx_w: np.ndarray, rate_bps: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(T_BC s, E_BC J) per offloaded task recorded on chain."""
        ...

    def submit_feedback(
        self, time_s: np.ndarray, provider: np.ndarray, feedback: np.ndarray, malicious: np.ndarray
    ) -> None: ...

    def advance(self, t_end_s: float) -> int:
        """Apply every feedback that has taken effect by `t_end_s`; returns how many."""
        ...


class _FeedbackQueue:
    """Feedback events waiting to take effect, applied in time order."""

    def __init__(self) -> None:
        self._parts: list[tuple[np.ndarray, ...]] = []
        self._time = np.zeros(0)
        self._rest: tuple[np.ndarray, ...] = (
            np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0, dtype=bool)
        )

    def push(self, time_s, provider, feedback, malicious) -> None:
        self._parts.append((time_s, provider, feedback, malicious))

    def _merge(self) -> None:
        if self._parts:
            cols = list(zip((self._time, *self._rest), *self._parts, strict=False))
            merged = [np.concatenate(c) for c in cols]
            self._time, self._rest = merged[0], tuple(merged[1:])
            self._parts.clear()

    def __len__(self) -> int:
        self._merge()
        return int(self._time.size)

    def pop_until(self, t: float):
        self._merge()
        due = self._time <= t
        if not due.any():
            return None
        idx = np.flatnonzero(due)
        idx = idx[np.argsort(self._time[idx], kind="stable")]
        out = tuple(c[idx] for c in self._rest)
        keep = ~due
        self._time = self._time[keep]
        self._rest = tuple(c[keep] for c in self._rest)
        return out


class NoChain:
    enabled = False
    admits_sybils = True

    def __init__(self, n_identities: int, trust: TrustConfig) -> None:
        self.reputation = ReputationTable(n_identities, trust)
        self._queue = _FeedbackQueue()

    def task_overhead(self, snr_mean_lin, p_tx_w, rate_bps):
        z = np.zeros(np.shape(rate_bps))
        return z, z

    def submit_feedback(self, time_s, provider, feedback, malicious) -> None:
        self._queue.push(time_s, provider, feedback, malicious)

    def advance(self, t_end_s: float) -> int:
        due = self._queue.pop_until(t_end_s)
        if due is None:
            return 0
        self.reputation.update(*due)
        return int(due[0].size)


class ClosedFormChain(NoChain):
    """The paper's closed-form chain overhead; feedback takes effect at the next block."""

    enabled = True
    admits_sybils = False

    def __init__(self, n_identities: int, trust: TrustConfig, comms: CommsConfig) -> None:
        super().__init__(n_identities, trust)
        self.trust = trust
        self.comms = comms
        self.shard_size = 3 * trust.shard_f + 1
        self._snr_th = channel.snr_threshold(trust.r_min_bps, comms.bandwidth_hz)
        self._k_a2a = 10.0 ** (comms.k_a2a_db / 10.0)

    def task_overhead(self, snr_mean_lin, p_tx_w, rate_bps):
        """Eq. 16 energy for the shard's consensus messages plus local validation; latency of
        disseminating the transaction to the shard with the expected number of attempts."""
        p_out = channel.outage_probability(self._k_a2a, snr_mean_lin, self._snr_th)
        p_out = np.minimum(p_out, 0.999)
        msg_bits = 8.0 * self.trust.msg_size_bytes
        e_bc = self.trust.e_validation_j + channel.consensus_tx_energy_j(
            self.shard_size, p_tx_w, msg_bits, rate_bps, p_out
        )
        t_bc = 8.0 * self.trust.tx_size_bytes / rate_bps / (1.0 - p_out)
        return t_bc, e_bc

    def advance(self, t_end_s: float) -> int:
        # feedback submitted at τ is committed in the block closing at the next multiple of the
        # block interval after τ
        bi = self.trust.block_interval_s
        committed_by = np.floor(t_end_s / bi + 1e-9) * bi
        due = self._queue.pop_until(committed_by - 1e-12)
        if due is None:
            return 0
        self.reputation.update(*due)
        return int(due[0].size)
