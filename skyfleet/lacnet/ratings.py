"""The reputation contract's ratings without consensus, for E episodes at once (E ≥ 1).

The model engines (`lacnet.chain.NoChain`, `ClosedFormChain`) and the batched env
(`lacnet.vec.VecLacnetEnv`) do not order signed transactions: they decide only *when* a
requester's record executes, and their records are the contract's happy path by construction
(`lacnet.chain._ContractFeed`). `Ratings` holds what that needs, once for every caller: each
identity's short- and long-term track of every env side by side (E, I, 2), so a rating updates
both in one pass; the pending records as the rows of `RECORD`, one column per record in
submission order; and the verified commitment lies applied per env. `execute_due(t, block)`
rates the records released by `t` whose commitment's block came before `block`, each env's in
release order (ties: submission), with `trust.contract.ReputationContract._rate`'s rule (the
audit's speed check, the credibility weight w = R_requester / max R, Eqs. 17-19):

- record by record, compiled (`kernels.rate`, numba), for any E;
- without the kernels: one env record by record in Python (the same function, uncompiled);
  E > 1 envs in numpy rounds, one record of every env per round.

All three are the same IEEE-754 operations in the same order per env, so the same numbers bit
for bit as `trust.reputation.ReputationTable.update_weighted` on the contract's records
(`tests/test_lacnet_chain.py`, `tests/test_lacnet_vec.py`).
"""

from __future__ import annotations

import math

import numpy as np

from skyfleet.config import TrustConfig
from skyfleet.jit import compiled
from skyfleet.lacnet import kernels
from skyfleet.lacnet.loops import split_columns
from skyfleet.lacnet.offloading import round_order
from skyfleet.trust.audit import AUDIT_TOLERANCE
from skyfleet.trust.contract import AUDIT_SEVERITY, MIN_ACCUSER_WEIGHT

RECORD = ("env", "time", "req", "prov", "fb", "cycles", "t_comp", "f_commit", "after")
"""The rows of the pending records, one column per record in submission order; `after`: the
block whose commitment it waits for (it executes in a later block; −1 without the chain, where
a record executes at the end of the slot it is released in)."""


def fused(tracks: np.ndarray, lam: float) -> np.ndarray:
    """R = λ R_s + (1 − λ) R_l of tracks (…, 2) [short, long] (`ReputationTable.score`)."""
    return lam * tracks[..., 0] + (1.0 - lam) * tracks[..., 1]


def audited_lie(cycles: np.ndarray, t_comp: np.ndarray, f_commit: np.ndarray) -> np.ndarray:
    """The audit's verdict per record: the observed rate below the committed one by more than
    the tolerance (`trust.audit`; no time measured: no lie)."""
    with np.errstate(divide="ignore"):
        f_obs = np.where(t_comp > 0, cycles / np.where(t_comp > 0, t_comp, 1.0), np.inf)
    return f_obs < (1.0 - AUDIT_TOLERANCE) * f_commit


def _appended(
    pending: np.ndarray,
    env: np.ndarray,
    time_s: np.ndarray,
    requester: np.ndarray,
    provider: np.ndarray,
    feedback: np.ndarray,
    cycles: np.ndarray,
    t_comp_s: np.ndarray,
    f_commit_hz: np.ndarray,
    after: float,
) -> tuple:
    """`pending` (`RECORD` rows) with the J new records after its columns, and the earliest
    release among the new ones."""
    old, j = pending.shape[1], time_s.shape[0]
    out = np.empty((pending.shape[0], old + j))
    out[:, :old] = pending
    earliest = math.inf
    for k in range(j):  # the rows of `RECORD`
        c = old + k
        out[0, c] = env[k]
        out[1, c] = time_s[k]
        out[2, c] = requester[k]
        out[3, c] = provider[k]
        out[4, c] = feedback[k]
        out[5, c] = cycles[k]
        out[6, c] = t_comp_s[k]
        out[7, c] = f_commit_hz[k]
        out[8, c] = after
        earliest = time_s[k] if time_s[k] < earliest else earliest
    return out, earliest


def _split_due(pending: np.ndarray, t: float, block: float) -> tuple:
    """The records released by `t` whose commitment's block is before `block` (columns in
    submission order), the rest, and the earliest release among the rest (inf: none)."""
    due = np.empty(pending.shape[1], dtype=np.bool_)
    for c in range(pending.shape[1]):
        due[c] = pending[1, c] <= t and pending[8, c] < block
    d, rest = split_columns(pending, due)
    earliest = math.inf
    for r in range(rest.shape[1]):
        earliest = rest[1, r] if rest[1, r] < earliest else earliest
    return d, rest, earliest


appended = compiled(_appended)
split_due = compiled(_split_due)
"""The pending records' loops compiled (numba), or the Python loops (`SKYFLEET_JIT=0`)."""


class Ratings:
    """The tracks, pending records and lie counts of `num_envs` episodes over `n_identities`
    identities each (see the module docstring)."""

    def __init__(self, num_envs: int, n_identities: int, trust: TrustConfig) -> None:
        self.num_envs = num_envs
        self.trust = trust
        self.tracks = np.full((num_envs, n_identities, 2), trust.r_init)
        """(E, I, 2) [short, long] per identity."""
        self._score = fused(self.tracks, trust.fusion_lambda)
        """(E, I) the fused scores, kept current as the tracks change."""
        self.pending = np.zeros((len(RECORD), 0))
        self._earliest = math.inf
        """No pending record is released before this time."""
        self.audit_lies = np.zeros(num_envs, dtype=np.int64)
        """Verified commitment lies applied per env (the contract's `totals.lies`)."""

    @property
    def score(self) -> np.ndarray:
        """(E, I) fused reputation per identity (a copy)."""
        return self._score.copy()

    def push(
        self,
        env: np.ndarray | float,
        time_s: np.ndarray,
        requester: np.ndarray,
        provider: np.ndarray,
        feedback: np.ndarray,
        cycles: np.ndarray,
        t_compute_s: np.ndarray,
        f_commit_hz: np.ndarray,
        after: int,
    ) -> None:
        """Queue J records, the fields of `RECORD` as (J,) arrays (`env` may be one number for
        all): when each requester learns the outcome, who rated whom, the feedback F, the
        audit's inputs and the block whose commitment each waits for."""
        j = len(time_s)
        if not j:
            return
        env = np.asarray(env, dtype=np.float64)
        if env.ndim == 0:
            env = np.full(j, env)
        fields = (env, time_s, requester, provider, feedback, cycles, t_compute_s, f_commit_hz)
        self.pending, earliest = appended(self.pending, *fields, float(after))
        self._earliest = min(self._earliest, earliest)

    def execute_due(self, t: float, block: int) -> None:
        """Rate, as block number `block` (0 without the chain), the records released by `t`
        whose commitment's block came before it, each env's in release order (ties:
        submission, the pending order)."""
        if t < self._earliest:
            return
        d, self.pending, self._earliest = split_due(self.pending, float(t), float(block))
        if not d.shape[1]:
            return
        rate = kernels.rate
        if rate is None and self.num_envs == 1:
            rate = kernels._rate  # the same loop, uncompiled: one env's few records a slot
        if rate is not None:
            self._walk(rate, d)
        else:
            self._rounds(d)

    def _walk(self, rate, d: np.ndarray) -> None:
        """The due records `d` one by one in release order (ties: submission, the pending
        order, which a stable sort keeps), so each env's in its own order; envs share
        nothing, so how they interleave is moot."""
        tr = self.trust
        rate(
            d[1].argsort(kind="stable"),
            d,
            self.tracks,
            self._score,
            self.audit_lies,
            tr.beta_s,
            tr.beta_l,
            tr.fusion_lambda,
            tr.r_penalty,
            MIN_ACCUSER_WEIGHT,
            AUDIT_SEVERITY,
            1.0 - AUDIT_TOLERANCE,
        )

    def _rounds(self, d: np.ndarray) -> None:
        """The due records `d` in numpy rounds: round r rates the r-th record of every env."""
        # self-ratings change nothing: drop them, then each env's records in release order
        # (ties: submission, the pending order, which lexsort keeps)
        d = d[:, d[2] != d[3]]
        if not d.shape[1]:
            return
        tr = self.trust
        order = np.lexsort((d[1], d[0]))
        perm, bounds = round_order(d[0, order])
        by_round = order[perm]
        env_f, _, req_f, prov_f, fb_all, cyc, t_comp, f_commit, _ = d[:, by_round]
        lam, bs0, bl0, pen = tr.fusion_lambda, tr.beta_s, tr.beta_l, tr.r_penalty
        n_id = self.tracks.shape[1]
        tracks = self.tracks.reshape(-1, 2)  # (E·I, 2) a view: [short, long] per row
        beta0 = np.array([bs0, bl0])
        lie_all = audited_lie(cyc, t_comp, f_commit)
        lie_any = np.logical_or.reduceat(lie_all, bounds[:-1]).tolist()
        env = env_f.astype(np.int64)
        i_prv = env * n_id + prov_f.astype(np.int64)
        fb_col = fb_all[:, None]
        # the fused scores, identity-major (I, E) so that each env's max is one vectorised
        # reduction; kept up to date as the tracks change (the `score` property's formula)
        e = self.num_envs
        score_t = np.ascontiguousarray(self._score.T)
        score_f = score_t.reshape(-1)
        s_req = req_f.astype(np.int64) * e + env
        s_prv = prov_f.astype(np.int64) * e + env
        for r in range(len(bounds) - 1):
            sl = slice(bounds[r], bounds[r + 1])
            ev = env[sl]
            mx = score_t.max(axis=0, initial=1e-12)[ev]
            # the contract clips the weight to [0, 1]; here it is in [0, 1] already (a score is
            # a convex mix of tracks in [0, 1], over a max no smaller than it)
            w = score_f[s_req[sl]] / mx
            ip = i_prv[sl]
            mal = lie_all[sl] & (w >= MIN_ACCUSER_WEIGHT) if lie_any[r] else None
            if mal is None or not mal.any():  # both tracks in one pass
                b = w[:, None] * beta0
                new = (1.0 - b) * tracks[ip] + b * fb_col[sl]
                tracks[ip] = new = np.minimum(np.maximum(new, 0.0), 1.0)
                score_f[s_prv[sl]] = fused(new, lam)
                continue
            ip_all = ip
            bs, bl = w * bs0, w * bl0
            s, lv = tracks[ip, 0], tracks[ip, 1]
            self.audit_lies += np.bincount(ev[mal], minlength=e)
            fbm = np.where(mal, 0.0, fb_all[sl])
            for rep_i in range(AUDIT_SEVERITY):
                if rep_i:  # the malicious branch again, on the lies only
                    ip, mal, bs, bl, fbm = ip[mal], mal[mal], bs[mal], bl[mal], fbm[mal]
                    s, lv = tracks[ip, 0], tracks[ip, 1]
                s = np.where(mal, s - bs * pen, (1.0 - bs) * s + bs * fbm)
                lv = (1.0 - bl) * lv + bl * np.where(mal, 0.0, fbm)
                tracks[ip, 0] = np.minimum(np.maximum(s, 0.0), 1.0)
                tracks[ip, 1] = np.minimum(np.maximum(lv, 0.0), 1.0)
            score_f[s_prv[sl]] = fused(tracks[ip_all], lam)
        self._score[:] = score_t.T
