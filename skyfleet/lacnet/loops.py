"""The slot's phases as loops over the flat arrays of the batch (`lacnet.slot` calls them).

A phase of a slot touches each task, job or aircraft a handful of times; in numpy that is one
call per operation, each on 20-1,600 elements, and at a slot's sizes the calls' own cost is
most of the phase. Here each phase's arithmetic is one loop (compiled by `skyfleet.jit`;
`SKYFLEET_JIT=0` runs the same Python), written with the numpy code's operations in its order:
IEEE-754 float64 additions, products, quotients and square roots, numpy's tie rule for
minimum and maximum (the second operand on a tie), and sums in the order `np.bincount` adds.
So the numbers are those of the numpy phases, bit for bit. What numpy computes differently
from a scalar loop stays numpy in the phase: the logarithms of the Shannon rates (numpy's SIMD
log2 and the C library's differ in the last bit), pairwise sums, and the random draws.
"""

from __future__ import annotations

import numpy as np

from skyfleet.jit import compiled
from skyfleet.lacnet.kernels import fifo_walk, walk


def _fifo(
    j_prov: np.ndarray,
    j_arr: np.ndarray,
    j_cyc: np.ndarray,
    j_f: np.ndarray,
    j_dl: np.ndarray,
    busy: np.ndarray,
    j_adm: np.ndarray,
    j_fb: np.ndarray,
    j_fb_f: np.ndarray,
    fb_delay_s: float,
) -> tuple:
    """`offloading.schedule_fifo` of the jobs (busy (CPUs,) updated in place): the jobs walked
    in (arrival, CPU, index) order (`kernels.walk`). Returns (start, finish, cycles done,
    on time, CPU, frequency, declined) per job."""
    j = j_prov.shape[0]
    by_cpu = np.argsort(j_prov, kind="mergesort")
    queue = by_cpu[np.argsort(j_arr[by_cpu], kind="mergesort")]  # lexsort((cpu, arrival))
    cpu = j_prov.copy()
    f = j_f.copy()
    start, finish, done = np.zeros(j), np.zeros(j), np.zeros(j)
    declined = np.zeros(j, dtype=np.bool_)
    ha, hp, hk = np.zeros(j), np.zeros(j, dtype=np.int64), np.zeros(j, dtype=np.int64)
    _walk(queue, cpu, j_arr, j_cyc, f, j_dl, j_adm, j_fb, j_fb_f, fb_delay_s, busy, start,
          finish, done, declined, ha, hp, hk)  # fmt: skip
    on_time = np.empty(j, dtype=np.bool_)
    for k in range(j):
        done[k] = done[k] if done[k] < j_cyc[k] else j_cyc[k]  # a completed job did its cycles
        on_time[k] = finish[k] <= j_dl[k]
    return start, finish, done, on_time, cpu, f, declined


def _outcome(
    cpu: np.ndarray,
    f_hz: np.ndarray,
    done: np.ndarray,
    finish_s: np.ndarray,
    sched_declined: np.ndarray,
    q_idx: np.ndarray,
    q_job: np.ndarray,
    queued: np.ndarray,
    offloaded: np.ndarray,
    t_bc_s: np.ndarray,
    deadline_s: np.ndarray,
    t0_s: float,
    kappa: float,
    n: int,
) -> tuple:
    """Per job (J,) its CPU of its env, whether it ran on an aircraft and its computation
    energy κ f² × cycles done (none on the virtual CPU); per task (T,) its computation energy,
    whether declined, its latency (inf where it reached no CPU), whether done in time and
    whether accepted."""
    cpus = n + 1
    j = cpu.shape[0]
    cpu_local = np.empty(j, dtype=np.int64)
    on_fleet = np.empty(j, dtype=np.bool_)
    e_job = np.empty(j)
    for k in range(j):
        c = cpu[k] % cpus
        cpu_local[k] = c
        on_fleet[k] = c < n
        e_job[k] = kappa * (f_hz[k] * f_hz[k]) * done[k] if c < n else 0.0
    n_t = queued.shape[0]
    e_comp = np.zeros(n_t)
    latency = np.empty(n_t)
    declined = np.zeros(n_t, dtype=np.bool_)
    for t in range(n_t):
        latency[t] = np.inf
    for q in range(q_idx.shape[0]):
        t, k = q_idx[q], q_job[q]
        e_comp[t] = e_job[k]
        declined[t] = sched_declined[k]
        latency[t] = finish_s[k]
    ok = np.empty(n_t, dtype=np.bool_)
    accepted = np.empty(n_t, dtype=np.bool_)
    for t in range(n_t):
        latency[t] = latency[t] - t0_s + (0.0 if declined[t] else t_bc_s[t])
        ok[t] = queued[t] and latency[t] <= deadline_s[t] + 1e-9
        accepted[t] = offloaded[t] and not declined[t]
    return cpu_local, on_fleet, e_job, e_comp, declined, latency, ok, accepted


def _serve(
    t_env: np.ndarray,
    home: np.ndarray,
    row: np.ndarray,
    cycles: np.ndarray,
    deadline_s: np.ndarray,
    queued: np.ndarray,
    offloaded: np.ndarray,
    provider: np.ndarray,
    provider_row: np.ndarray,
    arrival_s: np.ndarray,
    cpu_fraction: np.ndarray,
    deadline_abs_s: np.ndarray,
    t_bc_s: np.ndarray,
    fl_env: np.ndarray,
    fl_provider: np.ndarray,
    fl_cycles: np.ndarray,
    fl_deadline_s: np.ndarray,
    f_alloc_hz: np.ndarray,
    admission: np.ndarray,
    busy: np.ndarray,
    t0_s: float,
    kappa: float,
    n: int,
    fb_delay_s: float,
) -> tuple:
    """`slot.serve`: the jobs, each env's queued tasks (in task order) then its fakes on the
    E·(N+1) CPUs, scheduled (`_fifo`; `busy` (E·(N+1),) updated in place), and what became of
    them (`_outcome`). Returns per job its env, each queued task's index and job (Q,), the
    schedule's seven (start, finish, cycles done, on time, CPU, frequency, declined), then
    `_outcome`'s arrays."""
    cpus = n + 1
    nq = 0
    for t in range(queued.shape[0]):
        if queued[t]:
            nq += 1
    nf = fl_env.shape[0]
    j = nq + nf
    env = np.empty(j, dtype=np.int64)
    for t in range(nf):
        env[nq + t] = fl_env[t]
    q_idx = np.empty(nq, dtype=np.int64)
    q = 0
    for t in range(queued.shape[0]):
        if queued[t]:
            q_idx[q] = t
            env[q] = t_env[t]
            q += 1
    order = np.argsort(env, kind="mergesort")  # each env's queued tasks, then its fakes
    pos_of = np.empty(j, dtype=np.int64)
    for k in range(j):
        pos_of[order[k]] = k
    j_env = np.empty(j, dtype=np.int64)
    j_prov = np.empty(j, dtype=np.int64)
    j_arr = np.empty(j)
    j_cyc = np.empty(j)
    j_f = np.empty(j)
    j_dl = np.empty(j)
    j_adm = np.empty(j, dtype=np.bool_)
    j_fb = np.empty(j, dtype=np.int64)
    j_fb_f = np.empty(j)
    q_job = np.empty(nq, dtype=np.int64)
    for q in range(nq):
        t = q_idx[q]
        k = pos_of[q]
        q_job[q] = k
        e = t_env[t]
        p = e * cpus + provider[t]
        j_env[k] = e
        j_prov[k] = p
        j_arr[k] = arrival_s[t]
        j_cyc[k] = cycles[t]
        j_f[k] = f_alloc_hz[provider_row[t]] * cpu_fraction[t]
        j_dl[k] = deadline_abs_s[t]
        j_adm[k] = offloaded[t] and admission[p]
        j_fb[k] = e * cpus + home[t]
        j_fb_f[k] = f_alloc_hz[row[t]]
    for t in range(nf):  # a fake job a victim declines is discarded on its env's virtual CPU
        k = pos_of[nq + t]
        e = fl_env[t]
        p = e * cpus + fl_provider[t]
        j_env[k] = e
        j_prov[k] = p
        j_arr[k] = t0_s
        j_cyc[k] = fl_cycles[t]
        j_f[k] = f_alloc_hz[e * n + fl_provider[t]]
        j_dl[k] = t0_s + fl_deadline_s[t]
        j_adm[k] = admission[p]
        j_fb[k] = e * cpus + n
        j_fb_f[k] = 1e30
    start, finish, done, on_time, cpu, f, sched_declined = fifo(
        j_prov, j_arr, j_cyc, j_f, j_dl, busy, j_adm, j_fb, j_fb_f, fb_delay_s
    )
    out = outcome(cpu, f, done, finish, sched_declined, q_idx, q_job, queued, offloaded,
                  t_bc_s, deadline_s, t0_s, kappa, n)  # fmt: skip
    return (j_env, q_idx, q_job, start, finish, done, on_time, cpu, f, sched_declined, *out)


_walk = walk if fifo_walk is None else fifo_walk
fifo = compiled(_fifo)
outcome = compiled(_outcome)
serve = compiled(_serve)
"""The phases' loops compiled (numba), or the Python loops themselves (`SKYFLEET_JIT=0`)."""
