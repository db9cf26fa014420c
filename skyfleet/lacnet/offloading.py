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

from dataclasses import dataclass

import numpy as np

from skyfleet.lacnet import kernels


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
    (arrival, CPU, index) order (`kernels.walk`): the jobs in one sorted list, merged with a
    small heap of the declined jobs' fallbacks as they arise — O(J log J). The walk is
    compiled by numba (`kernels.fifo_walk`: 11 µs for a slot's 25 jobs, 18 µs for 200); with
    the compiled loops off it runs in Python scalars (24 / 150 µs), and from
    `ROUNDS_MIN_JOBS` jobs on (a large batch of fleets) as numpy rounds over all CPUs at once
    instead (`_schedule_rounds`). All three give the same numbers, bit for bit. CPU indices
    need not be small: a batch of independent fleets is one call with each fleet's CPUs
    numbered apart (no CPU is shared, so each fleet's jobs keep their own order).
    """
    j = int(provider.size)
    if j == 0:
        e = np.zeros(0)
        zi = np.zeros(0, dtype=np.int64)
        zb = np.zeros(0, dtype=bool)
        return Schedule(e, e, e, zb, zi, e, zb)
    if (
        kernels.fifo_walk is None
        and j >= ROUNDS_MIN_JOBS
        and (admission is None or fallback_delay_s > 0.0)
    ):
        return _schedule_rounds(
            provider,
            arrival_s,
            cycles,
            f_hz,
            deadline_abs_s,
            busy_until_s,
            admission,
            fallback_cpu,
            fallback_f_hz,
            fallback_delay_s,
        )
    # (arrival, CPU, index): ties in arrival are served in CPU then index order (lexsort is
    # stable, so the index order is what is left of a tie)
    queue = np.lexsort((provider, arrival_s))
    cpu = np.array(provider, dtype=np.int64)
    f = np.array(f_hz, dtype=np.float64)
    adm = np.zeros(j, dtype=bool) if admission is None else np.asarray(admission, dtype=bool)
    fb_cpu = cpu if fallback_cpu is None else np.asarray(fallback_cpu, dtype=np.int64)
    fb_f = f if fallback_f_hz is None else np.asarray(fallback_f_hz, dtype=np.float64)
    ins = (queue, cpu, arrival_s, cycles, f, deadline_abs_s, adm, fb_cpu, fb_f)
    delay = float(fallback_delay_s)
    compiled = kernels.fifo_walk
    if compiled is not None:
        f64 = np.float64
        arrays = [np.asarray(x, dtype=f64) if x.dtype.kind == "f" else x for x in ins]
        busy = np.array(busy_until_s, dtype=f64)
        outs = (np.zeros(j), np.zeros(j), np.zeros(j), np.zeros(j, dtype=bool))  # start …
        heap = (np.zeros(j), np.zeros(j, dtype=np.int64), np.zeros(j, dtype=np.int64))
        compiled(*arrays, delay, busy, *outs, *heap)
    else:  # the same loop in Python scalars: on lists, several times faster than on arrays
        q_l, cpu_l, arr_l, cyc_l, f_l, dl_l, adm_l, fbc_l, fbf_l, busy_l = (
            x.tolist() for x in (*ins, busy_until_s)
        )
        start_l, finish_l, done_l, dec_l = [0.0] * j, [0.0] * j, [0.0] * j, [False] * j
        kernels.walk(
            q_l, cpu_l, arr_l, cyc_l, f_l, dl_l, adm_l, fbc_l, fbf_l, delay, busy_l,
            start_l, finish_l, done_l, dec_l, [0.0] * j, [0] * j, [0] * j,
        )  # fmt: skip
        cpu, f, busy = np.array(cpu_l, dtype=np.int64), np.array(f_l), np.array(busy_l)
        outs = (np.array(start_l), np.array(finish_l), np.array(done_l), np.array(dec_l))
    busy_until_s[:] = busy
    start, finish, done, declined = outs
    return Schedule(
        start,
        finish,
        np.minimum(done, cycles),  # clip rounding: a completed job did its cycles
        finish <= deadline_abs_s,
        cpu,
        f,
        declined,
    )


ROUNDS_MIN_JOBS = 700
"""From this many jobs `schedule_fifo` without the compiled walk serves all CPUs' queues in
numpy rounds: the Python walk costs about 1 µs a job, the rounds about 0.25 ms plus 0.4 µs a
job (a slot of N = 20, greedy: equal at about 700 jobs, a batch of E = 32; at E = 64 the rounds
take 0.6 of the walk's time)."""


def round_order(groups: np.ndarray) -> tuple[np.ndarray, list[int]]:
    """Rounds over queues: for items sorted by group (`groups`, each group's items in queue
    order), the permutation listing the first item of every group, then the second of every
    group, and so on (groups in their order within a round), and the bounds of the rounds in
    it (round r is `perm[bounds[r]:bounds[r + 1]]`)."""
    n = groups.size
    if n == 0:
        return np.zeros(0, dtype=np.intp), [0]
    head = np.empty(n, dtype=bool)  # the first item of its group
    head[0] = True
    np.not_equal(groups[1:], groups[:-1], out=head[1:])
    starts = np.flatnonzero(head)
    rank = np.arange(n) - np.repeat(starts, np.diff(np.append(starts, n)))  # place in queue
    counts = np.bincount(rank)
    # a stable sort of small integers is a radix sort (numpy: 16 bits or fewer)
    perm = np.argsort(rank.astype(np.int16) if counts.size < 1 << 15 else rank, kind="stable")
    return perm, np.concatenate([[0], np.cumsum(counts)]).tolist()


def _schedule_rounds(
    provider: np.ndarray, arrival_s: np.ndarray, cycles: np.ndarray, f_hz: np.ndarray,
    deadline_abs_s: np.ndarray, busy_until_s: np.ndarray, admission: np.ndarray | None,
    fallback_cpu: np.ndarray | None, fallback_f_hz: np.ndarray | None, fallback_delay_s: float,
) -> Schedule:  # fmt: skip
    """`schedule_fifo`'s recursion with the CPUs in parallel: round r serves the r-th job of
    every CPU's queue (each queue in (arrival, index) order), so a slot costs as many numpy
    rounds as the longest queue has jobs, not one Python step per job.

    A declined job's fallback joins another CPU's queue `fallback_delay_s` (> 0) after the
    decision, i.e. later in the walk's (arrival, CPU, index) order than the decision itself:
    every decision depends only on what comes before it in that order. So the queues are
    served for a guess of the declined set (first: none), the guess is replaced by the jobs
    that declined, and this repeats until the guess reproduces itself; that fixed point is
    the walk's own outcome (each decision follows from the earlier ones alone), reached in at
    most as many passes as the longest chain of declines that feed each other."""
    j = int(provider.size)
    idx = np.arange(j)
    fallback_cpu = provider if fallback_cpu is None else fallback_cpu
    fallback_f_hz = f_hz if fallback_f_hz is None else fallback_f_hz
    adm = np.zeros(j, dtype=bool) if admission is None else np.asarray(admission, dtype=bool)
    busy0 = np.asarray(busy_until_s, dtype=float).copy()
    w_own = cycles / f_hz  # the walk's cyc[k] / f[k] on the provider and on the fallback
    w_fb = cycles / fallback_f_hz
    fb_arr = arrival_s + fallback_delay_s
    # (CPU, arrival, job) as one integer per item, arrivals replaced by their rank among all
    # the arrivals an item can have (equal arrivals, equal rank), so a pass sorts one key
    arr_all = np.concatenate([arrival_s, fb_arr])
    srt = np.argsort(arr_all)
    a_rank = np.empty(2 * j, dtype=np.int64)
    a_rank[srt] = np.cumsum(np.concatenate([[0], np.diff(arr_all[srt]) != 0]))
    span = (int(a_rank.max()) + 1) * j
    key_own = provider.astype(np.int64) * span + a_rank[:j] * j + idx
    key_fb = fallback_cpu.astype(np.int64) * span + a_rank[j:] * j + idx
    # items 0..J-1: each job at its provider; J + k: job k's fallback (there while k is
    # guessed declined). A pass serves the queues of the CPUs whose items changed.
    cpu_all = np.concatenate([provider, fallback_cpu])
    key_all = np.concatenate([key_own, key_fb])
    w_all = np.concatenate([w_own, w_fb])
    chk_all = np.concatenate([adm, np.zeros(j, dtype=bool)])
    dl_all = np.concatenate([deadline_abs_s, deadline_abs_s])
    s_all = np.empty(2 * j)
    full_all = np.empty(2 * j)
    dec_all = np.zeros(2 * j, dtype=bool)
    busy = busy0.copy()
    guess = np.zeros(j, dtype=bool)
    dirty = np.ones(busy.size, dtype=bool)
    while True:
        present = np.concatenate([np.ones(j, dtype=bool), guess])
        items = np.flatnonzero(present & dirty[cpu_all])
        busy[dirty] = busy0[dirty]
        # each CPU's queue in (arrival, job) order; rank = place in its queue
        items = items[np.argsort(key_all[items])]
        perm, bounds = round_order(cpu_all[items])
        by_round = items[perm]
        c_r, a_r, w_r = cpu_all[by_round], arr_all[by_round], w_all[by_round]
        dl_r, chk_r = dl_all[by_round], chk_all[by_round]
        s_r = np.empty(by_round.size)
        full_r = np.empty(by_round.size)
        dec_r = np.zeros(by_round.size, dtype=bool)
        # rounds without an admission check decline nothing (dec_r stays False there)
        checks = np.logical_or.reduceat(chk_r, bounds[:-1]).tolist() if chk_r.size else []
        for r, check in enumerate(checks):
            sl = slice(bounds[r], bounds[r + 1])
            c = c_r[sl]
            b = busy[c]
            s = np.maximum(a_r[sl], b, out=s_r[sl])
            full = np.add(s, w_r[sl], out=full_r[sl])
            d = dl_r[sl]
            run = s < d  # the job starts before its deadline: it holds the CPU to min(full, T)
            if check:
                dec = np.greater(full, d, out=dec_r[sl])
                dec &= chk_r[sl]
                run = np.greater(run, dec)  # and it did not decline (bool: a > b is a & ~b)
            busy[c] = np.minimum(full, d, out=b, where=run)
        s_all[by_round] = s_r
        full_all[by_round] = full_r
        dec_all[by_round] = dec_r
        declined = dec_all[:j]
        changed = declined != guess
        if not changed.any():
            break
        dirty = np.zeros(busy.size, dtype=bool)
        dirty[fallback_cpu[changed]] = True
        guess = declined.copy()
    busy_until_s[:] = busy
    # each job's outcome: its fallback item where it declined, else its item at the provider
    pick = np.where(declined, idx + j, idx)
    start = s_all[pick]
    full = full_all[pick]
    dl = deadline_abs_s
    live = start < dl
    f_run = np.where(declined, fallback_f_hz, f_hz)
    done = np.where(live, (np.minimum(full, dl) - start) * f_run, 0.0)
    finish = np.where(live, full, np.inf)
    return Schedule(
        start,
        finish,
        np.minimum(done, cycles),
        finish <= dl,
        np.where(declined, fallback_cpu, provider).astype(np.int64),
        f_run,
        declined,
    )


def computation_energy_j(kappa: float, f_hz: np.ndarray, cycles: np.ndarray) -> np.ndarray:
    """E^comp = κ f² · cycles (paper Eq. 11 with D·C the executed cycles)."""
    return kappa * np.square(f_hz) * cycles


def transmission_energy_j(p_tx_w: np.ndarray, tx_time_s: np.ndarray) -> np.ndarray:
    """E^trans = P^trans · T^trans (paper Eq. 12)."""
    return p_tx_w * tx_time_s
