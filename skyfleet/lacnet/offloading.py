"""The computation model: one FIFO CPU per aircraft, local and offloaded tasks alike.

Latency (paper Eqs. 9-10): T^loc = D·C / f_i and T^off = D / R_ij + D·C / f_j, to which the
queue adds the wait behind earlier jobs at the provider. Each job runs at the CPU frequency the
provider allocated when it accepted the job (the paper's f_j^edge "allocated by aircraft j to
this task"). A job that cannot start before its deadline is abandoned without using the CPU; one
that starts but would finish late is aborted at its deadline (its cycles so far are spent).
An honest provider runs admission control: it declines at once an offloaded job it cannot finish
by the deadline, and the requester computes it itself.
Computation energy (Eq. 11) is κ f² times the cycles actually executed.
"""

from __future__ import annotations

import heapq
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
    cpu: np.ndarray
    """CPU that ran the job (its fallback CPU if the provider turned it down)."""
    f_hz: np.ndarray
    """Frequency the job ran at."""
    declined: np.ndarray
    """True where the provider's admission control turned the job down."""


def schedule_fifo(
    provider: np.ndarray,
    arrival_s: np.ndarray,
    cycles: np.ndarray,
    f_hz: np.ndarray,
    deadline_abs_s: np.ndarray,
    busy_until_s: np.ndarray,
    admission: np.ndarray | None = None,
    fallback_cpu: np.ndarray | None = None,
    fallback_f_hz: np.ndarray | None = None,
    fallback_delay_s: float = 0.0,
) -> Schedule:
    """Queue jobs on their providers' CPUs in arrival order; updates `busy_until_s` in place.

    provider: (J,) CPU index; arrival_s: (J,) when the job's data is at the provider;
    cycles: (J,) work; f_hz: (J,) frequency the job runs at; deadline_abs_s: (J,) absolute
    deadline (inf: run to completion). busy_until_s: (P,) when each CPU becomes free.

    Admission control (optional): where `admission` is True, a provider that cannot finish the
    job by its deadline turns it down at once; the job then joins `fallback_cpu` (the
    requester's own CPU) `fallback_delay_s` later at `fallback_f_hz`, with the same deadline.

    A FIFO queue is a sequential recursion (each start depends on the previous end on the same
    CPU; abandon, abort and fallback make it non-linear), so the jobs are walked once in
    (arrival, CPU, index) order as Python scalars: the jobs in one sorted list, merged with a
    small heap of the declined jobs' fallbacks as they arise — O(J log J), and for the tens of
    jobs of a slot several times faster than numpy rounds over tiny arrays. CPU indices need
    not be small: a batch of independent fleets is one call with each fleet's CPUs numbered
    apart (no CPU is shared, so each fleet's jobs keep their own order).
    """
    j = int(provider.size)
    if j == 0:
        e = np.zeros(0)
        zi = np.zeros(0, dtype=np.int64)
        zb = np.zeros(0, dtype=bool)
        return Schedule(e, e, e, zb, zi, e, zb)
    cpu = provider.tolist()
    arr = arrival_s.tolist()
    cyc = cycles.tolist()
    f = f_hz.tolist()
    dl = deadline_abs_s.tolist()
    adm = [False] * j if admission is None else admission.tolist()
    fb_cpu = cpu if fallback_cpu is None else fallback_cpu.tolist()
    fb_f = f if fallback_f_hz is None else fallback_f_hz.tolist()
    busy = busy_until_s.tolist()
    start = [0.0] * j
    finish = [0.0] * j
    done = [0.0] * j
    declined = [False] * j
    inf = float("inf")
    # (arrival, cpu, index): ties in arrival are served in CPU then index order
    queue = np.lexsort((np.arange(j), provider, arrival_s)).tolist()
    side: list[tuple[float, int, int]] = []  # declined jobs on their way to the fallback CPU
    nxt = 0
    while nxt < j or side:
        if side and (nxt == j or side[0] < (arr[queue[nxt]], cpu[queue[nxt]], queue[nxt])):
            a, p, k = heapq.heappop(side)
        else:
            k = queue[nxt]
            nxt += 1
            a, p = arr[k], cpu[k]
        s = a if a > busy[p] else busy[p]
        full = s + cyc[k] / f[k]
        if adm[k] and not declined[k] and full > dl[k]:
            declined[k] = True
            p2 = fb_cpu[k]
            cpu[k] = p2
            f[k] = fb_f[k]
            heapq.heappush(side, (a + fallback_delay_s, p2, k))
            continue
        start[k] = s
        if s < dl[k]:
            end = full if full < dl[k] else dl[k]
            finish[k] = full
            done[k] = (end - s) * f[k]
            busy[p] = end
        else:  # cannot start before its deadline: abandoned, CPU untouched
            finish[k] = inf
    busy_until_s[:] = busy
    finish_a = np.array(finish)
    return Schedule(
        np.array(start),
        finish_a,
        np.minimum(np.array(done), cycles),  # clip rounding: a completed job did its cycles
        finish_a <= deadline_abs_s,
        np.array(cpu, dtype=np.int64),
        np.array(f),
        np.array(declined),
    )


def computation_energy_j(kappa: float, f_hz: np.ndarray, cycles: np.ndarray) -> np.ndarray:
    """E^comp = κ f² · cycles (paper Eq. 11 with D·C the executed cycles)."""
    return kappa * np.square(f_hz) * cycles


def transmission_energy_j(p_tx_w: np.ndarray, tx_time_s: np.ndarray) -> np.ndarray:
    """E^trans = P^trans · T^trans (paper Eq. 12)."""
    return p_tx_w * tx_time_s
