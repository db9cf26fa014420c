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

    A FIFO queue is a sequential recursion (each start depends on the previous end on the same
    CPU, and abandon/abort make it non-linear), so after one vectorised sort the jobs are walked
    once as Python scalars: O(J log J), and for the tens of jobs of a slot several times faster
    than numpy rounds over tiny arrays.
    """
    j = int(provider.size)
    if j == 0:
        e = np.zeros(0)
        return Schedule(e, e, e, np.zeros(0, dtype=bool))
    order = np.lexsort((arrival_s, provider)).tolist()
    prov = provider.tolist()
    arr = arrival_s.tolist()
    dur = (cycles / f_hz).tolist()
    dl = deadline_abs_s.tolist()
    f = f_hz.tolist()
    busy = busy_until_s.tolist()
    start = [0.0] * j
    finish = [0.0] * j
    done = [0.0] * j
    inf = float("inf")
    for k in order:
        p = prov[k]
        s = arr[k] if arr[k] > busy[p] else busy[p]
        start[k] = s
        if s < dl[k]:
            full = s + dur[k]
            end = full if full < dl[k] else dl[k]
            finish[k] = full
            done[k] = (end - s) * f[k]
            busy[p] = end
        else:  # cannot start before its deadline: abandoned, CPU untouched
            finish[k] = inf
    busy_until_s[:] = busy
    finish_a = np.array(finish)
    # clip rounding so a completed job reports exactly its cycles
    return Schedule(
        np.array(start), finish_a, np.minimum(np.array(done), cycles), finish_a <= deadline_abs_s
    )


def computation_energy_j(kappa: float, f_hz: np.ndarray, cycles: np.ndarray) -> np.ndarray:
    """E^comp = κ f² · cycles (paper Eq. 11 with D·C the executed cycles)."""
    return kappa * np.square(f_hz) * cycles


def transmission_energy_j(p_tx_w: np.ndarray, tx_time_s: np.ndarray) -> np.ndarray:
    """E^trans = P^trans · T^trans (paper Eq. 12)."""
    return p_tx_w * tx_time_s
