"""What an aircraft observes: the observation layout, its scales and the neighbour table.

This module owns the agents' view of the world. `observe` is a pure function of a
`NeighbourTable` — per observing aircraft (one row each), its own state in physical units, the
summary of the task batch homed on it, and K neighbour slots — so the fast-path env (R = N
rows, built by `fleet_table` from its arrays) and a software-in-the-loop agent (R = 1, built by
`table_for_one` from its own beacon table) produce the same vector from the same data.
`global_state` is the centralised critic's state from the same named parts.

It imports numpy, the scenario config and the package's compiler switch only (no gymnasium,
no PettingZoo); its loops over rows are compiled where numba is (`skyfleet.jit`).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from skyfleet.config import Scenario
from skyfleet.jit import compiled

OBS_BOUND = 1.0e3
"""Every observation and state feature is clipped to ±OBS_BOUND."""


@dataclass(frozen=True)
class ObsLayout:
    """Where each feature sits in an agent's observation vector, and its scale.

    Every feature is divided by its scale, so `value_phys = obs[slice] * scale`.
    """

    k: int
    own_names: tuple[str, ...] = (
        "x",
        "y",
        "altitude",
        "vx",
        "vy",
        "cpu_max",
        "backlog",
        "f_alloc",
        "reputation",
    )
    batch_names: tuple[str, ...] = ("count", "bits", "cycles", "min_deadline", "upload")
    nbr_names: tuple[str, ...] = (
        "mask",
        "dx",
        "dy",
        "rate",
        "backlog",
        "cpu_max",
        "reputation",
        "f_alloc",
    )

    @property
    def own(self) -> slice:
        return slice(0, len(self.own_names))

    @property
    def batch(self) -> slice:
        a = len(self.own_names)
        return slice(a, a + len(self.batch_names))

    @property
    def nbr_start(self) -> int:
        return len(self.own_names) + len(self.batch_names)

    @property
    def dim(self) -> int:
        return self.nbr_start + self.k * len(self.nbr_names)

    def own_index(self, name: str) -> int:
        return self.own_names.index(name)

    def batch_index(self, name: str) -> int:
        return self.nbr_start - len(self.batch_names) + self.batch_names.index(name)

    def nbr_index(self, name: str) -> np.ndarray:
        """Indices (K,) of one neighbour feature across the K slots."""
        return self.nbr_start + np.arange(self.k) * len(self.nbr_names) + self.nbr_names.index(name)


STATE_BATCH_FEATURES = ("count", "cycles")
"""The batch features `state()` carries beside every own feature of `ObsLayout`."""


@dataclass(frozen=True)
class Scales:
    """Physical units per observation unit (see `ObsLayout`)."""

    length_m: float
    altitude_m: float
    speed_mps: float
    cpu_hz: float
    time_s: float
    bits: float
    cycles: float
    rate_bps: float
    range_m: float
    count: float = 4.0

    @classmethod
    def for_scenario(cls, sc: Scenario) -> Scales:
        """The scales of a scenario (the env and a SIL agent of it observe alike)."""
        return cls(
            length_m=max(sc.flight.area_x_m, sc.flight.area_y_m),
            altitude_m=sc.flight.altitude_max_m,
            speed_mps=sc.flight.v_max_mps,
            cpu_hz=sc.tasks.cpu_max_hz,
            time_s=sc.reward.delay_ref_s,
            bits=2.0 * sc.tasks.data_max_bits,
            cycles=sc.tasks.cpu_max_hz * sc.sim.slot_s,
            rate_bps=sc.comms.bandwidth_hz * 10.0,
            range_m=sc.comms.a2a_range_m,
        )


class NeighbourTable(NamedTuple):
    """What R observing aircraft know, one row each, in physical units.

    Own state (R,) or (R, 3); the batch summary of the tasks homed on the aircraft (R,); and K
    neighbour slots (R, K) or (R, K, 3). Slots where `nbr_valid` is False may hold anything
    (they observe as zeros). Reputations are as observed: zeros where the agents do not see
    the chain's reputation.
    """

    pos_enu_m: np.ndarray
    """(R, 3) own position, ENU m."""
    vel_enu_mps: np.ndarray
    """(R, ≥2) own velocity, ENU m/s (x and y are observed)."""
    cpu_max_hz: np.ndarray
    """(R,) own f^max."""
    backlog_s: np.ndarray
    """(R,) own CPU queue still to run at the start of the slot, s."""
    f_alloc_hz: np.ndarray
    """(R,) CPU frequency allocated in the last slot."""
    reputation: np.ndarray
    """(R,) own reputation as observed."""
    task_count: np.ndarray
    """(R,) tasks homed on the aircraft this slot."""
    task_bits: np.ndarray
    """(R,) their total data, bits."""
    task_cycles: np.ndarray
    """(R,) their total work, cycles."""
    task_min_deadline_s: np.ndarray
    """(R,) their tightest T^max, s (ignored where `task_count` is 0)."""
    task_max_upload_s: np.ndarray
    """(R,) their longest upload from the ground device, s (0 without tasks)."""
    nbr_valid: np.ndarray
    """(R, K) bool: the slot holds a neighbour."""
    nbr_pos_enu_m: np.ndarray
    """(R, K, 3) the neighbour's position, ENU m."""
    nbr_rate_bps: np.ndarray
    """(R, K) A2A rate to the neighbour at P_max."""
    nbr_backlog_s: np.ndarray
    """(R, K) the neighbour's backlog, s."""
    nbr_cpu_max_hz: np.ndarray
    """(R, K) the neighbour's f^max."""
    nbr_reputation: np.ndarray
    """(R, K) the neighbour identity's reputation as observed."""
    nbr_f_alloc_hz: np.ndarray
    """(R, K) the neighbour's allocated CPU frequency."""


class Neighbour(NamedTuple):
    """One neighbour as a beacon reports it (the per-slot data of `NeighbourTable`)."""

    pos_enu_m: Sequence[float]
    rate_bps: float
    backlog_s: float
    cpu_max_hz: float
    reputation: float
    f_alloc_hz: float


# ---------------------------------------------------------------------- the observation


OWN_FEATURES = ("x", "y", "altitude", "vx", "vy", "cpu_max", "backlog", "f_alloc", "reputation")
"""The own features an `ObsLayout` may name, in `_observe_rows`' order."""
BATCH_FEATURES = ("count", "bits", "cycles", "min_deadline", "upload")
"""The batch features an `ObsLayout` may name, in `_observe_rows`' order."""
NBR_FEATURES = ("mask", "dx", "dy", "rate", "backlog", "cpu_max", "reputation", "f_alloc")
"""The neighbour features an `ObsLayout` may name, in `_observe_rows`' order."""


def _clipped32(x: float, lo: np.float32, hi: np.float32) -> np.float32:
    """x rounded to float32, then clipped to [lo, hi] (NaN stays NaN, as `np.clip` keeps it)."""
    v = np.float32(x)
    return lo if v < lo else (hi if v > hi else v)


clipped32 = compiled(_clipped32)


def _observe_rows(
    own_idx: np.ndarray,
    batch_idx: np.ndarray,
    nbr_idx: np.ndarray,
    k: int,
    scale: np.ndarray,
    bound: float,
    pos: np.ndarray,
    vel: np.ndarray,
    cpu: np.ndarray,
    backlog: np.ndarray,
    f_alloc: np.ndarray,
    rep: np.ndarray,
    count: np.ndarray,
    bits: np.ndarray,
    cycles: np.ndarray,
    min_dl: np.ndarray,
    upload: np.ndarray,
    valid: np.ndarray,
    n_pos: np.ndarray,
    n_rate: np.ndarray,
    n_backlog: np.ndarray,
    n_cpu: np.ndarray,
    n_rep: np.ndarray,
    n_f: np.ndarray,
    obs: np.ndarray,
    mask: np.ndarray,
) -> None:
    """Each row's features into `obs` (R, dim) float32 and its mask into `mask` (R, K+1):
    every feature is its physical value over its scale (`scale`: the `Scales` fields in order),
    rounded to float32 once and clipped to ±`bound`; the layout's columns take the features
    `own_idx`, `batch_idx` (into `OWN_FEATURES`, `BATCH_FEATURES`) and, per slot, `nbr_idx`
    (into `NBR_FEATURES`), zero in an empty slot. Offsets are each position over the A2A
    range, then their difference."""
    length, alt, speed, cpu_hz, time_s, bits_s, cycles_s, rate_s, range_m, count_s = scale
    n_own, n_batch, n_nbr = own_idx.shape[0], batch_idx.shape[0], nbr_idx.shape[0]
    lo, hi = np.float32(-bound), np.float32(bound)
    for r in range(obs.shape[0]):
        own = (
            pos[r, 0] / length, pos[r, 1] / length, pos[r, 2] / alt, vel[r, 0] / speed,
            vel[r, 1] / speed, cpu[r] / cpu_hz, backlog[r] / time_s, f_alloc[r] / cpu_hz, rep[r],
        )  # fmt: skip
        for j in range(n_own):
            obs[r, j] = clipped32(own[own_idx[j]], lo, hi)
        dl = min_dl[r] if count[r] > 0 else 0.0
        per_batch = (
            count[r] / count_s, bits[r] / bits_s, cycles[r] / cycles_s, dl / time_s,
            upload[r] / time_s,
        )  # fmt: skip
        for j in range(n_batch):
            obs[r, n_own + j] = clipped32(per_batch[batch_idx[j]], lo, hi)
        x, y = pos[r, 0] / range_m, pos[r, 1] / range_m
        mask[r, 0] = 1
        for s in range(k):
            c0 = n_own + n_batch + s * n_nbr
            mask[r, 1 + s] = 1 if valid[r, s] else 0
            if not valid[r, s]:
                for j in range(n_nbr):
                    obs[r, c0 + j] = 0.0
                continue
            nb = (
                1.0, n_pos[r, s, 0] / range_m - x, n_pos[r, s, 1] / range_m - y,
                n_rate[r, s] / rate_s, n_backlog[r, s] / time_s, n_cpu[r, s] / cpu_hz,
                n_rep[r, s], n_f[r, s] / cpu_hz,
            )  # fmt: skip
            for j in range(n_nbr):
                obs[r, c0 + j] = clipped32(nb[nbr_idx[j]], lo, hi)


observe_rows = compiled(_observe_rows)
"""`_observe_rows` compiled (numba), or the Python loop itself where `SKYFLEET_JIT=0`."""


@functools.lru_cache(maxsize=16)
@functools.lru_cache(maxsize=16)
def _columns(layout: ObsLayout) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The feature behind each of the layout's own, batch and neighbour columns (per layout,
    as `_scale_row` per scales: the loop only reads them)."""
    own, batch, nbr = (
        np.array([known.index(name) for name in names], dtype=np.int64)
        for names, known in (
            (layout.own_names, OWN_FEATURES),
            (layout.batch_names, BATCH_FEATURES),
            (layout.nbr_names, NBR_FEATURES),
        )
    )
    return own, batch, nbr


@functools.lru_cache(maxsize=16)
def _scale_row(s: Scales) -> np.ndarray:
    return np.array([getattr(s, f.name) for f in dataclasses.fields(s)], dtype=np.float64)


def observe(
    layout: ObsLayout, scales: Scales, table: NeighbourTable
) -> tuple[np.ndarray, np.ndarray]:
    """Observations (R, dim) float32 and action masks (R, K+1) int8 of the table's rows.

    Every feature is its physical value over its scale, clipped to ±OBS_BOUND; empty neighbour
    slots are zero; mask column 0 (compute locally) is always 1, column 1 + j is slot j's
    `nbr_valid`. The clip on the float32 values gives what clipping the float64 ones and then
    rounding gives (rounding is monotonic and ±OBS_BOUND is a float32).
    """
    r = table.cpu_max_hz.shape[0]
    k = layout.k
    obs = np.empty((r, layout.dim), dtype=np.float32)
    mask = np.empty((r, k + 1), dtype=np.int8)
    t = table
    observe_rows(
        *_columns(layout), k, _scale_row(scales), OBS_BOUND, t.pos_enu_m, t.vel_enu_mps,
        t.cpu_max_hz, t.backlog_s, t.f_alloc_hz, t.reputation, t.task_count, t.task_bits,
        t.task_cycles, t.task_min_deadline_s, t.task_max_upload_s, t.nbr_valid,
        t.nbr_pos_enu_m, t.nbr_rate_bps, t.nbr_backlog_s, t.nbr_cpu_max_hz, t.nbr_reputation,
        t.nbr_f_alloc_hz, obs, mask,
    )  # fmt: skip
    return obs, mask


def global_state(
    layout: ObsLayout, scales: Scales, table: NeighbourTable, reputation: np.ndarray
) -> np.ndarray:
    """The centralised critic's state (R·(own + |STATE_BATCH_FEATURES|),) float32: per row the
    own features of `layout` (with `reputation` (R,) in place of the observed one, so the
    critic sees it even where the actors do not) and the batch's `STATE_BATCH_FEATURES`,
    normalised like the observations and clipped to ±OBS_BOUND."""
    state = ObsLayout(0, layout.own_names, STATE_BATCH_FEATURES, ())
    rep = np.asarray(reputation, dtype=np.float64)
    return observe(state, scales, table._replace(reputation=rep))[0].ravel()


# ---------------------------------------------------------------------- building the table


def select_neighbours(
    dist_m: np.ndarray,
    identity_owner: np.ndarray,
    own_identity: np.ndarray,
    admitted: np.ndarray,
    range_m: float,
    k: int,
) -> np.ndarray:
    """(N, K) identities in each aircraft's neighbour slots, nearest first (−1: empty).

    dist_m: (N, N) distances between aircraft; identity_owner: (I,) the aircraft behind each
    identity; own_identity: (N, I) True where the identity is the observer's own; admitted:
    (I,) identities that may be offered. An identity is a neighbour when admitted, not the
    observer's and its aircraft within `range_m`; ties keep identity order.
    """
    d = dist_m[:, identity_owner]  # (N, I) 3-D distance to each identity's aircraft
    d[own_identity] = np.inf
    d[:, ~admitted] = np.inf
    d[d > range_m] = np.inf
    return nearest(d, k)


_INF_KEY = int(np.array(np.inf).view(np.int64))


def _nearest_pick(key: np.ndarray, k: int, low: int, inf_key: int, out: np.ndarray) -> None:
    """`nearest`'s slots from each row's sorted keys (rows, I) into `out` (rows, K)."""
    for r in range(key.shape[0]):
        for s in range(k):
            out[r, s] = key[r, s] & low if s < key.shape[1] and key[r, s] < inf_key else -1


nearest_pick = compiled(_nearest_pick)
"""`_nearest_pick` compiled (numba), or the Python loop itself where `SKYFLEET_JIT=0`."""


def nearest(dist_m: np.ndarray, k: int) -> np.ndarray:
    """(…, K) indices of the K smallest entries of each row of `dist_m` (…, I), non-negative
    float64 distances (inf: not eligible), nearest first, ties in index order; −1 where a row
    has fewer than K finite entries.

    One sort of int64 keys (numpy's, vectorised): a non-negative float64's bits order like its
    value, so each key is the distance's bits with its lowest ⌈log2 I⌉ mantissa bits replaced by
    the index. Two distances that agree but for those bits (a relative difference below
    2^(⌈log2 I⌉ − 52), ≈ 1e-14 at I = 24) count as equal and keep index order, as exactly equal
    ones do.
    """
    i = dist_m.shape[-1]
    low = (1 << max(1, (i - 1).bit_length())) - 1
    key = (np.ascontiguousarray(dist_m, dtype=np.float64).view(np.int64) & ~low) | np.arange(i)
    key.sort(axis=-1)
    out = np.empty((*dist_m.shape[:-1], k), dtype=np.int64)
    nearest_pick(key.reshape(-1, i), k, low, _INF_KEY, out.reshape(-1, k))
    return out


class BatchSummary(NamedTuple):
    """Per aircraft, the tasks homed on it this slot (R,) each (see `NeighbourTable`)."""

    n_tasks: np.ndarray
    bits: np.ndarray
    cycles: np.ndarray
    min_deadline_s: np.ndarray
    max_upload_s: np.ndarray


def _batch_summary(
    home: np.ndarray,
    data_bits: np.ndarray,
    cycles: np.ndarray,
    deadline_s: np.ndarray,
    upload_s: np.ndarray,
    rows: int,
    deadline_max_s: float,
) -> BatchSummary:
    """Sum up a slot's tasks (T,) by the row `home` (T,) they sit on (in task order, as
    `np.bincount` adds); a row without tasks has min deadline `deadline_max_s` and max
    upload 0."""
    count = np.zeros(rows, dtype=np.int64)
    bits = np.zeros(rows)
    cyc = np.zeros(rows)
    min_dl = np.full(rows, deadline_max_s)
    max_up = np.zeros(rows)
    for t in range(home.shape[0]):
        h = home[t]
        count[h] += 1
        bits[h] += data_bits[t]
        cyc[h] += cycles[t]
        min_dl[h] = min_dl[h] if min_dl[h] < deadline_s[t] else deadline_s[t]
        max_up[h] = max_up[h] if max_up[h] > upload_s[t] else upload_s[t]
    return BatchSummary(count, bits, cyc, min_dl, max_up)


batch_summary = compiled(_batch_summary)
"""`_batch_summary` compiled (numba), or the Python loop itself where `SKYFLEET_JIT=0`."""


def _gather_neighbours(
    nbr: np.ndarray,
    owner: np.ndarray,
    pair: np.ndarray,
    pos: np.ndarray,
    backlog: np.ndarray,
    cpu: np.ndarray,
    f_alloc: np.ndarray,
    reputation: np.ndarray,
    rate_pad: np.ndarray,
) -> tuple:
    """`fleet_table`'s neighbour slots (E·N, K, …): valid, position, rate at P_max, backlog,
    f^max, reputation (0 where `reputation` (E, I) has no columns) and allocated frequency of
    each slot's identity (identity 0's in an empty slot)."""
    e_n, n, k = nbr.shape
    rows = e_n * n
    valid = np.empty((rows, k), dtype=np.bool_)
    n_pos = np.empty((rows, k, 3))
    rate = np.empty((rows, k))
    n_bl = np.empty((rows, k))
    n_cpu = np.empty((rows, k))
    n_rep = np.zeros((rows, k))
    n_f = np.empty((rows, k))
    has_rep = reputation.shape[1] > 0
    for e in range(e_n):
        for i in range(n):
            r = e * n + i
            for s in range(k):
                j = nbr[e, i, s]
                valid[r, s] = j >= 0
                j = j if j >= 0 else 0
                phys = owner[e, j]
                g = e * n + phys
                for c in range(3):
                    n_pos[r, s, c] = pos[g, c]
                rate[r, s] = rate_pad[e, pair[i, phys]]
                n_bl[r, s] = backlog[g]
                n_cpu[r, s] = cpu[g]
                n_f[r, s] = f_alloc[g]
                if has_rep:
                    n_rep[r, s] = reputation[e, j]
    return valid, n_pos, rate, n_bl, n_cpu, n_rep, n_f


gather_neighbours = compiled(_gather_neighbours)
"""`_gather_neighbours` compiled (numba), or the Python loop itself where `SKYFLEET_JIT=0`."""


def fleet_table(
    nbr: np.ndarray,
    identity_owner: np.ndarray,
    pair: np.ndarray,
    pos_enu_m: np.ndarray,
    vel_enu_mps: np.ndarray,
    cpu_max_hz: np.ndarray,
    backlog_s: np.ndarray,
    f_alloc_hz: np.ndarray,
    reputation: np.ndarray | None,
    rate_pmax_pad_bps: np.ndarray,
    batch: BatchSummary,
) -> NeighbourTable:
    """The table of E whole fleets (R = E·N rows, env-major) from their arrays: `nbr`
    (E, N, K) neighbour identities (−1: empty), `identity_owner` (E, I), per aircraft
    (E, N, …) arrays (or their (E·N, …) rows), `reputation` (E, I) per identity (None: not
    observed, zeros), `rate_pmax_pad_bps` (E, P+1) the A2A rate at P_max of each unordered
    pair with `pair` (N, N) the index of each ordered pair into it, `batch` over the E·N rows.
    Arrays are gathered, not copied where avoidable: the table describes the slot it was built
    in."""
    e, n, k = nbr.shape
    rows = e * n
    flat_pos = pos_enu_m.reshape(rows, 3)
    flat_backlog = backlog_s.reshape(rows)
    flat_cpu = cpu_max_hz.reshape(rows)
    flat_f = f_alloc_hz.reshape(rows)
    if reputation is None:
        rep, reputation = np.zeros(rows), np.zeros((e, 0))
    else:
        rep = reputation[:, :n].ravel()
    valid, n_pos, n_rate, n_backlog, n_cpu, n_rep, n_f = gather_neighbours(
        nbr, identity_owner, pair, flat_pos, flat_backlog, flat_cpu, flat_f, reputation,
        rate_pmax_pad_bps,
    )  # fmt: skip
    return NeighbourTable(
        pos_enu_m=flat_pos,
        vel_enu_mps=vel_enu_mps.reshape(rows, 2),
        cpu_max_hz=flat_cpu,
        backlog_s=flat_backlog,
        f_alloc_hz=flat_f,
        reputation=rep,
        task_count=batch.n_tasks,
        task_bits=batch.bits,
        task_cycles=batch.cycles,
        task_min_deadline_s=batch.min_deadline_s,
        task_max_upload_s=batch.max_upload_s,
        nbr_valid=valid,
        nbr_pos_enu_m=n_pos,
        nbr_rate_bps=n_rate,
        nbr_backlog_s=n_backlog,
        nbr_cpu_max_hz=n_cpu,
        nbr_reputation=n_rep,
        nbr_f_alloc_hz=n_f,
    )


def table_for_one(
    k: int,
    pos_enu_m: Sequence[float],
    vel_enu_mps: Sequence[float],
    cpu_max_hz: float,
    backlog_s: float,
    f_alloc_hz: float,
    reputation: float,
    batch: BatchSummary,
    neighbours: Sequence[Neighbour],
) -> NeighbourTable:
    """The one-row table (R = 1) of a single aircraft from its own state, its batch summary
    (`batch_summary` with `rows=1`) and up to K neighbours in slot order (the rest empty)."""
    if len(neighbours) > k:
        raise ValueError(f"{len(neighbours)} neighbours for {k} slots")
    nb = np.zeros((1, k, 6))
    pos = np.zeros((1, k, 3))
    for j, b in enumerate(neighbours):
        pos[0, j] = b.pos_enu_m
        nb[0, j] = (1.0, b.rate_bps, b.backlog_s, b.cpu_max_hz, b.reputation, b.f_alloc_hz)
    return NeighbourTable(
        pos_enu_m=np.asarray(pos_enu_m, dtype=np.float64).reshape(1, 3),
        vel_enu_mps=np.asarray(vel_enu_mps, dtype=np.float64).reshape(1, -1),
        cpu_max_hz=np.array([cpu_max_hz], dtype=np.float64),
        backlog_s=np.array([backlog_s], dtype=np.float64),
        f_alloc_hz=np.array([f_alloc_hz], dtype=np.float64),
        reputation=np.array([reputation], dtype=np.float64),
        task_count=batch.n_tasks,
        task_bits=batch.bits,
        task_cycles=batch.cycles,
        task_min_deadline_s=batch.min_deadline_s,
        task_max_upload_s=batch.max_upload_s,
        nbr_valid=nb[..., 0] == 1.0,
        nbr_pos_enu_m=pos,
        nbr_rate_bps=nb[..., 1],
        nbr_backlog_s=nb[..., 2],
        nbr_cpu_max_hz=nb[..., 3],
        nbr_reputation=nb[..., 4],
        nbr_f_alloc_hz=nb[..., 5],
    )
