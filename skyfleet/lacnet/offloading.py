"""The computation model: one FIFO CPU per aircraft, local and offloaded tasks alike.

Latency (paper Eqs. 9-10): T^loc = D·C / f_i and T^off = D / R_ij + D·C / f_j, to which the
queue adds the wait behind earlier jobs at the provider. Each job runs at the CPU frequency the
provider allocated when it accepted the job (the paper's f_j^edge "allocated by aircraft j to
this task"). A job that cannot start before its deadline is abandoned without using the CPU; one
that starts but would finish late is aborted at its deadline (its cycles so far are spent).
Computation energy (Eq. 11) is κ f² times the cycles actually executed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Schedule:
    """Outcome of scheduling one slot's jobs (arrays shaped like the inputs)."""

    start_s: np.ndarray
    """When the job got the CPU (sim time, s)."""
    finish_s: np.ndarray
    """When the full job would complete (sim time, s); inf for abandoned jobs."""
    cycles_done: np.ndarray
    """CPU cycles actually executed (less than the job when aborted or abandoned)."""
    on_time: np.ndarray
    """True where the job completes no later than its deadline."""


def schedule_fifo(
    provider: np.ndarray,
    arrival_s: np.ndarray,
    cycles: np.ndarray,
    f_hz: np.ndarray,
    deadline_abs_s: np.ndarray,
    busy_until_s: np.ndarray,
) -> Schedule:
    """Queue jobs on their providers' CPUs in arrival order; updates `busy_until_s` in place.

    provider: (J,) CPU index; arrival_s: (J,) when the job's data is at the provider;
    cycles: (J,) work; f_hz: (J,) frequency the job runs at; deadline_abs_s: (J,) absolute
    deadline (inf: run to completion). busy_until_s: (P,) when each CPU becomes free.
    Jobs on distinct CPUs are independent; the r-th job of every CPU is handled in one
    vectorised round, so the cost is O(J) numpy work in max-jobs-per-CPU rounds.
    """
    j = provider.size
    start = np.empty(j)
    finish = np.empty(j)
    done = np.zeros(j)
    if j == 0:
        return Schedule(start, finish, done, np.zeros(0, dtype=bool))
    order = np.lexsort((arrival_s, provider))
    p_sorted = provider[order]
    first = np.r_[True, p_sorted[1:] != p_sorted[:-1]]
    seg_start = np.flatnonzero(first)
    rank = np.arange(j) - np.repeat(seg_start, np.diff(np.r_[seg_start, j]))
    for r in range(int(rank.max()) + 1):
        idx = order[rank == r]
        p = provider[idx]
        s = np.maximum(arrival_s[idx], busy_until_s[p])
        full = s + cycles[idx] / f_hz[idx]
        dl = deadline_abs_s[idx]
        runs = s < dl
        end = np.where(runs, np.minimum(full, dl), s)
        start[idx] = s
        finish[idx] = np.where(runs, full, np.inf)
        done[idx] = np.where(runs, (end - s) * f_hz[idx], 0.0)
        # clip rounding so a completed job reports exactly its cycles
        done[idx] = np.minimum(done[idx], cycles[idx])
        busy_until_s[p] = end
    return Schedule(start, finish, done, finish <= deadline_abs_s)


def computation_energy_j(kappa: float, f_hz: np.ndarray, cycles: np.ndarray) -> np.ndarray:
    """E^comp = κ f² · cycles (paper Eq. 11 with D·C the executed cycles)."""
    return kappa * np.square(f_hz) * cycles


def transmission_energy_j(p_tx_w: np.ndarray, tx_time_s: np.ndarray) -> np.ndarray:
    """E^trans = P^trans · T^trans (paper Eq. 12)."""
    return p_tx_w * tx_time_s
