"""Minimum separation d_min (constraint C2), enforced on the fleet's positions every slot.

`enforce_separation` takes the previous (feasible) positions and this slot's candidate positions
and returns positions in which every pair is at least d_min apart (3-D distance), never moving an
aircraft farther than its C1 budget v_max·Δt from its previous position nor outside the area.
Besides the slot-end positions (the paper's C2), it checks the closest approach during the slot
with each aircraft moving on the straight segment from its previous to its new position, so two
aircraft cannot pass through each other between two slot instants ("tunnelling"):

1. a few vectorised push iterations move each pair that ends the slot too close apart in the
   horizontal plane, each aircraft by half the missing horizontal distance, then re-clamp to the
   C1 budget and the area;
2. the final guarantee: every aircraft still in a violating pair (slot end or swept) is held at
   its previous position; repeated until no pair violates. A pair of held aircraft is static at
   feasible previous positions, so this terminates (at worst with every aircraft held, i.e. the
   previous configuration).

`place_initial` draws a feasible start configuration.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numpy.typing import NDArray

from skyfleet.config import FlightConfig

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

_PUSH_MARGIN = 1.0e-6
"""Relative overshoot of a push, so that rounding never leaves a pushed pair just short."""


def pairwise_distance_m(pos_enu_m: FloatArray) -> FloatArray:
    """3-D distances between all aircraft, (N, N), diagonal +inf."""
    diff = pos_enu_m[:, None, :] - pos_enu_m[None, :, :]
    d = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))
    np.fill_diagonal(d, np.inf)
    return d


def min_separation_m(pos_enu_m: FloatArray) -> float:
    """Smallest 3-D distance between two aircraft (inf for fewer than two)."""
    if len(pos_enu_m) < 2:
        return math.inf
    return float(pairwise_distance_m(pos_enu_m).min())


def _squared_distances(pos_enu_m: FloatArray) -> FloatArray:
    """(N, N) squared 3-D distances (diagonal 0), exact per pair (no Gram-matrix shortcut)."""
    x, y, z = pos_enu_m[:, 0], pos_enu_m[:, 1], pos_enu_m[:, 2]
    dx = x[:, None] - x
    dy = y[:, None] - y
    dz = z[:, None] - z
    return dx * dx + dy * dy + dz * dz


def violating_pairs(pos_enu_m: FloatArray, d_min_m: float) -> BoolArray:
    """(N, N) symmetric mask of pairs closer than d_min (diagonal False)."""
    viol = _squared_distances(pos_enu_m) < d_min_m * d_min_m
    np.fill_diagonal(viol, False)
    return viol


def swept_squared_distances(prev_pos_enu_m: FloatArray, pos_enu_m: FloatArray) -> FloatArray:
    """(N, N) smallest squared distance of each pair during the slot (diagonal 0).

    Each aircraft moves on the straight segment from ``prev_pos_enu_m`` to ``pos_enu_m``; the
    relative position r(τ) = r0 + τ·dr, τ in [0, 1], is closest at τ* = clip(−r0·dr/|dr|², 0, 1).
    """
    p = prev_pos_enu_m
    d = pos_enu_m - prev_pos_enu_m
    r0 = [p[:, k, None] - p[:, k] for k in range(3)]
    dr = [d[:, k, None] - d[:, k] for k in range(3)]
    c = r0[0] * r0[0] + r0[1] * r0[1] + r0[2] * r0[2]
    b = r0[0] * dr[0] + r0[1] * dr[1] + r0[2] * dr[2]
    a = dr[0] * dr[0] + dr[1] * dr[1] + dr[2] * dr[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        tau = np.where(a > 0.0, np.clip(-b / a, 0.0, 1.0), 0.0)
    return np.maximum(c + tau * (2.0 * b + tau * a), 0.0)


@functools.lru_cache(maxsize=64)
def _upper_pairs(n: int) -> tuple[NDArray[np.intp], NDArray[np.intp], FloatArray | None]:
    """Pair indices i < j and, for small fleets, the (P, N) incidence matrix (row: e_i − e_j)."""
    i, j = np.triu_indices(n, 1)
    inc = None
    if n <= _INCIDENCE_MAX_N:
        inc = np.zeros((i.size, n))
        inc[np.arange(i.size), i] = 1.0
        inc[np.arange(i.size), j] = -1.0
        inc.setflags(write=False)
    i.setflags(write=False)
    j.setflags(write=False)
    return i, j, inc


_INCIDENCE_MAX_N = 64
"""Up to this fleet size, pair differences are one small matmul instead of two gathers."""


def _check_pairs(
    prev_pos_enu_m: FloatArray, pos_enu_m: FloatArray, d2min: float
) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.bool_]]:
    """Swept-violating pairs (i < j) and, for each, whether it also violates at the slot end.

    A pair whose start distance |r0| is at least d_min + |dr| (dr: relative displacement over
    the slot) cannot come closer than d_min, so only the rest get the exact closest approach.
    """
    iu, ju, inc = _upper_pairs(prev_pos_enu_m.shape[0])
    disp = pos_enu_m - prev_pos_enu_m
    if inc is not None:
        r0 = inc @ prev_pos_enu_m
        dr = inc @ disp
    else:
        r0 = np.take(prev_pos_enu_m, iu, axis=0) - np.take(prev_pos_enu_m, ju, axis=0)
        dr = np.take(disp, iu, axis=0) - np.take(disp, ju, axis=0)
    c = np.einsum("ij,ij->i", r0, r0)
    a = np.einsum("ij,ij->i", dr, dr)
    reach = np.sqrt(a) + math.sqrt(d2min)
    near = np.nonzero(c < reach * reach)[0]
    if near.size == 0:
        return iu[:0], ju[:0], np.zeros(0, dtype=bool)
    r0, dr, c, a = r0[near], dr[near], c[near], a[near]
    b = np.einsum("ij,ij->i", r0, dr)
    # a = 0 implies b = 0 (no relative motion): τ* = 0.
    tau = np.minimum(np.maximum(-b / np.maximum(a, 1e-300), 0.0), 1.0)
    bad = c + tau * (2.0 * b + tau * a) < d2min
    sel = near[bad]
    return iu[sel], ju[sel], (c + 2.0 * b + a)[bad] < d2min


def swept_violating_pairs(
    prev_pos_enu_m: FloatArray, pos_enu_m: FloatArray, d_min_m: float
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Index arrays (i, j), i < j, of the pairs that come closer than d_min during the slot.

    Same straight-segment model as `swept_squared_distances`, on the N(N−1)/2 pairs.
    """
    i, j, _ = _check_pairs(prev_pos_enu_m, pos_enu_m, d_min_m * d_min_m)
    return i, j


def swept_violations(
    prev_pos_enu_m: FloatArray, pos_enu_m: FloatArray, d_min_m: float
) -> BoolArray:
    """(N, N) symmetric mask of pairs that come closer than d_min at any time during the slot."""
    n = prev_pos_enu_m.shape[0]
    i, j = swept_violating_pairs(prev_pos_enu_m, pos_enu_m, d_min_m)
    viol = np.zeros((n, n), dtype=bool)
    viol[i, j] = True
    viol[j, i] = True
    return viol


def _clamp_displacement(
    prev_xy: FloatArray, xy: FloatArray, budget_m: float, area_xy_m: tuple[float, float]
) -> FloatArray:
    """Shrink each displacement to at most budget_m, then clip into the area (both keep C1)."""
    disp = xy - prev_xy
    norm = np.sqrt(np.einsum("ij,ij->i", disp, disp))
    scale = np.minimum(1.0, budget_m / np.maximum(norm, 1e-300))
    out = prev_xy + disp * scale[:, None]
    # Projection onto the (convex) area does not move a point farther from prev (inside it).
    np.clip(out[:, 0], 0.0, area_xy_m[0], out=out[:, 0])
    np.clip(out[:, 1], 0.0, area_xy_m[1], out=out[:, 1])
    return out


def enforce_separation(
    prev_pos_enu_m: FloatArray,
    cand_pos_enu_m: FloatArray,
    d_min_m: float,
    budget_m: float,
    area_xy_m: tuple[float, float],
    push_iters: int = 3,
) -> tuple[FloatArray, BoolArray, BoolArray]:
    """Make ``cand_pos_enu_m`` satisfy C2 without breaking C1 or the area.

    Returns (pos_enu_m (N, 3), held (N,) — kept at the previous position, pushed (N,) — moved by
    a push). Altitudes (z) are taken from the candidate and never changed. ``prev_pos_enu_m``
    must itself satisfy C2 (checked only when the fallback runs out of aircraft to hold).
    """
    n = cand_pos_enu_m.shape[0]
    held = np.zeros(n, dtype=bool)
    pushed = np.zeros(n, dtype=bool)
    if n < 2 or d_min_m <= 0.0:
        return cand_pos_enu_m, held, pushed
    d2min = d_min_m * d_min_m
    bad_i, bad_j, end_bad = _check_pairs(prev_pos_enu_m, cand_pos_enu_m, d2min)
    if bad_i.size == 0:
        return cand_pos_enu_m, held, pushed
    pos = cand_pos_enu_m.copy()
    prev_xy = prev_pos_enu_m[:, :2]
    for _ in range(push_iters):
        if not end_bad.any():
            break
        i, j = bad_i[end_bad], bad_j[end_bad]
        dxy = pos[i, :2] - pos[j, :2]
        dz = pos[i, 2] - pos[j, 2]
        horiz = np.hypot(dxy[:, 0], dxy[:, 1])
        need = np.sqrt(np.maximum(d2min - dz * dz, 0.0)) * (1.0 + _PUSH_MARGIN)
        deficit = 0.5 * np.maximum(need - horiz, 0.0)
        # Unit vector from j to i; a pair stacked in xy is split along x (i to +x, j to −x).
        stacked = horiz < 1e-9
        inv = np.where(stacked, 0.0, deficit / np.where(stacked, 1.0, horiz))
        fx = np.where(stacked, deficit, dxy[:, 0] * inv)
        fy = dxy[:, 1] * inv
        push_x = np.bincount(i, fx, minlength=n) - np.bincount(j, fx, minlength=n)
        push_y = np.bincount(i, fy, minlength=n) - np.bincount(j, fy, minlength=n)
        pushed[i] = True
        pushed[j] = True
        pos[:, 0] += push_x
        pos[:, 1] += push_y
        pos[:, :2] = _clamp_displacement(prev_xy, pos[:, :2], budget_m, area_xy_m)
        bad_i, bad_j, end_bad = _check_pairs(prev_pos_enu_m, pos, d2min)
    while bad_i.size:
        offenders = np.zeros(n, dtype=bool)
        offenders[bad_i] = True
        offenders[bad_j] = True
        offenders &= ~held
        if not offenders.any():
            raise ValueError(
                f"separation cannot be restored: aircraft {int(bad_i[0])} and {int(bad_j[0])} "
                f"violate d_min = {d_min_m} m "
                "at their previous positions (the previous state was infeasible)"
            )
        held |= offenders
        pos[offenders] = prev_pos_enu_m[offenders]
        bad_i, bad_j, _ = _check_pairs(prev_pos_enu_m, pos, d2min)
    pushed &= ~held
    return pos, held, pushed


def place_initial(
    cfg: FlightConfig, n: int, rng: np.random.Generator, batch: int = 64, max_rounds: int = 200
) -> FloatArray:
    """n positions (N, 3) uniform in the area with pairwise 3-D separation ≥ d_min.

    Altitudes are uniform in [altitude_min_m, altitude_max_m]. Random sequential placement: each
    aircraft takes the first of ``batch`` candidates per round that clears the ones placed;
    raises ValueError naming the numbers if ``max_rounds`` rounds find none.
    """
    if n < 0:
        raise ValueError(f"n = {n}: expected a non-negative number of aircraft")
    pos = np.empty((n, 3))
    d2min = cfg.d_min_m * cfg.d_min_m
    lo = np.array([0.0, 0.0, cfg.altitude_min_m])
    hi = np.array([cfg.area_x_m, cfg.area_y_m, cfg.altitude_max_m])
    for i in range(n):
        for _ in range(max_rounds):
            cand = lo + (hi - lo) * rng.random((batch, 3))
            if i == 0:
                pos[0] = cand[0]
                break
            diff = cand[:, None, :] - pos[None, :i, :]
            ok = (np.einsum("ijk,ijk->ij", diff, diff) >= d2min).all(axis=1)
            if ok.any():
                pos[i] = cand[int(np.argmax(ok))]
                break
        else:
            raise ValueError(
                f"cannot place {n} aircraft {cfg.d_min_m} m apart in a "
                f"{cfg.area_x_m} m × {cfg.area_y_m} m area (altitudes "
                f"[{cfg.altitude_min_m}, {cfg.altitude_max_m}] m): aircraft {i} found no free "
                f"spot in {batch * max_rounds} random candidates"
            )
    return pos


__all__ = [
    "enforce_separation",
    "min_separation_m",
    "pairwise_distance_m",
    "place_initial",
    "swept_squared_distances",
    "swept_violating_pairs",
    "swept_violations",
    "violating_pairs",
]
