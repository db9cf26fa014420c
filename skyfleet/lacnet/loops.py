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
    j_env: np.ndarray,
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
    """`offloading.schedule_fifo` of the jobs, env-major (`j_env`; busy (CPUs,) updated in
    place): each env's jobs walked in (arrival, CPU, index) order (`kernels.walk`). Envs share
    no CPU, so walking them one after the other gives what one walk of all the jobs gives, and
    each env's few jobs sort by insertion. Returns (start, finish, cycles done, on time, CPU,
    frequency, declined) per job."""
    j = j_prov.shape[0]
    queue = np.arange(j)
    cpu = j_prov.copy()
    f = j_f.copy()
    start, finish, done = np.zeros(j), np.zeros(j), np.zeros(j)
    declined = np.zeros(j, dtype=np.bool_)
    ha, hp, hk = np.zeros(j), np.zeros(j, dtype=np.int64), np.zeros(j, dtype=np.int64)
    lo = 0
    while lo < j:
        hi = lo + 1
        while hi < j and j_env[hi] == j_env[lo]:
            hi += 1
        for a in range(lo + 1, hi):  # queue[lo:hi] sorted by (arrival, CPU, index)
            q = queue[a]
            key = (j_arr[q], j_prov[q], q)
            b = a
            while b > lo and (j_arr[queue[b - 1]], j_prov[queue[b - 1]], queue[b - 1]) > key:
                queue[b] = queue[b - 1]
                b -= 1
            queue[b] = q
        _walk(queue[lo:hi], cpu, j_arr, j_cyc, f, j_dl, j_adm, j_fb, j_fb_f, fb_delay_s, busy,
              start, finish, done, declined, ha, hp, hk)  # fmt: skip
        lo = hi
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
    busy_until_s: np.ndarray,
    t0_s: float,
    kappa: float,
    n: int,
    fb_delay_s: float,
) -> tuple:
    """`slot.serve`: the jobs, each env's queued tasks (in task order) then its fakes on the
    E·(N+1) CPUs (each env's N aircraft, busy until `busy_until_s` (E, N), and its virtual
    CPU, free from `t0_s`), scheduled (`_fifo`), and what became of them (`_outcome`). Returns
    per job its env, each queued task's index and job (Q,), the schedule's seven (start,
    finish, cycles done, on time, CPU, frequency, declined), `_outcome`'s arrays, and when
    each aircraft's CPU is free after them (E, N)."""
    cpus = n + 1
    e_n = busy_until_s.shape[0]
    busy = np.empty(e_n * cpus)
    for e in range(e_n):
        for c in range(n):
            busy[e * cpus + c] = busy_until_s[e, c]
        busy[e * cpus + n] = t0_s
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
    # each env's queued tasks, then its fakes: a stable counting sort of `env`
    first = np.zeros(e_n + 1, dtype=np.int64)
    for k in range(j):
        first[env[k] + 1] += 1
    for e in range(e_n):
        first[e + 1] += first[e]
    pos_of = np.empty(j, dtype=np.int64)
    for k in range(j):
        pos_of[k] = first[env[k]]
        first[env[k]] += 1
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
        j_env, j_prov, j_arr, j_cyc, j_f, j_dl, busy, j_adm, j_fb, j_fb_f, fb_delay_s
    )
    out = outcome(cpu, f, done, finish, sched_declined, q_idx, q_job, queued, offloaded,
                  t_bc_s, deadline_s, t0_s, kappa, n)  # fmt: skip
    free = np.empty((e_n, n))
    for e in range(e_n):
        for c in range(n):
            free[e, c] = busy[e * cpus + c]
    return (j_env, q_idx, q_job, start, finish, done, on_time, cpu, f, sched_declined, *out, free)


def _decide(
    target: np.ndarray,
    control: np.ndarray,
    low: np.ndarray,
    high: np.ndarray,
    mask: np.ndarray,
    nbr: np.ndarray,
    k: int,
    owner: np.ndarray,
    n_id: int,
    own_id: np.ndarray,
    v_xy: np.ndarray,
    p_tx: np.ndarray,
    f_alloc: np.ndarray,
    slot: np.ndarray,
    chosen: np.ndarray,
    provider: np.ndarray,
    n_invalid: np.ndarray,
) -> None:
    """`slot.decide` of the rows (target (E, N), control (E, N, 4), bounds (1 or E, N, 4),
    mask (E·N·(K+1),), nbr (E·N·K,), owner (E·I,), own_id (1 or E, N)) into the clipped
    controls `v_xy` (E·N, 2), `p_tx` and `f_alloc` (E·N,), and `slot`, `chosen`, `provider`
    (E·N,) and `n_invalid` (E,)."""
    e_n, n = target.shape
    for e in range(e_n):
        b = e if low.shape[0] > 1 else 0
        o = e if own_id.shape[0] > 1 else 0
        bad = 0
        for i in range(n):
            r = e * n + i
            for c in range(4):
                x = control[e, i, c]
                x = x if np.isfinite(x) else 0.0
                x = x if x > low[b, i, c] else low[b, i, c]
                x = x if x < high[b, i, c] else high[b, i, c]
                if c < 2:
                    v_xy[r, c] = x
                elif c == 2:
                    p_tx[r] = x
                else:
                    f_alloc[r] = x
            t = target[e, i]
            s = min(max(t, 0), k)
            if not (0 <= t <= k and mask[r * (k + 1) + s] == 1):
                s = 0
                bad += 1
            slot[r] = s
            ch = nbr[r * k + max(s - 1, 0)] if s > 0 else own_id[o, i]
            chosen[r] = ch
            provider[r] = owner[e * n_id + ch]
        n_invalid[e] = bad


decide = compiled(_decide)


def _offload_links(
    t_env: np.ndarray,
    home: np.ndarray,
    row: np.ndarray,
    p_tx_w: np.ndarray,
    provider_id: np.ndarray,
    provider: np.ndarray,
    pair: np.ndarray,
    gain_pad: np.ndarray,
    n: int,
) -> tuple:
    """`slot.offload`'s gathers per task (T,): its home's power, chosen identity and provider
    (and its row), whether offloaded, the pair (home, provider) and its power gain."""
    n_t = home.shape[0]
    p_tx = np.empty(n_t)
    prov_id = np.empty(n_t, dtype=np.int64)
    prov = np.empty(n_t, dtype=np.int64)
    prow = np.empty(n_t, dtype=np.int64)
    off = np.empty(n_t, dtype=np.bool_)
    t_pair = np.empty(n_t, dtype=np.int64)
    gain = np.empty(n_t)
    for t in range(n_t):
        r = row[t]
        p_tx[t] = p_tx_w[r]
        prov_id[t] = provider_id[r]
        p = provider[r]
        prov[t] = p
        prow[t] = t_env[t] * n + p
        off[t] = p != home[t]
        t_pair[t] = pair[home[t], p]
        gain[t] = gain_pad[t_env[t], t_pair[t]]
    return p_tx, prov_id, prov, prow, off, t_pair, gain


def _offload_fate(
    off: np.ndarray,
    role: np.ndarray,
    u: np.ndarray,
    p_tx_w: np.ndarray,
    tx_rate_bps: np.ndarray,
    data_bits: np.ndarray,
    upload_s: np.ndarray,
    deadline_s: np.ndarray,
    t_bc_s: np.ndarray,
    attacking: bool,
    byzantine: int,
    selfish: int,
    p_drop: float,
    p_tamper: float,
    selfish_cpu_fraction: float,
    t0_s: float,
) -> tuple:
    """`slot.offload` per task (T,) from its provider's role (`role` per task) and its
    uniform `u`: transmission time and energy, dropped, tampered, CPU share, queued, arrival
    and absolute deadline less the chain's overhead `t_bc_s`."""
    n_t = off.shape[0]
    tx_s = np.empty(n_t)
    e_tx = np.empty(n_t)
    dropped = np.empty(n_t, dtype=np.bool_)
    tampered = np.empty(n_t, dtype=np.bool_)
    cpu_frac = np.empty(n_t)
    queued = np.empty(n_t, dtype=np.bool_)
    arrival = np.empty(n_t)
    deadline_abs = np.empty(n_t)
    for t in range(n_t):
        if off[t]:
            r = tx_rate_bps[t]
            tx_s[t] = data_bits[t] / (r if r > 1.0 else 1.0)
        else:
            tx_s[t] = 0.0
        byz = role[t] == byzantine and attacking
        drop = byz and u[t] < p_drop
        tamper = byz and not drop and u[t] < p_drop + p_tamper
        dropped[t] = off[t] and drop
        tampered[t] = off[t] and tamper
        free_rider = role[t] == selfish and attacking
        cpu_frac[t] = selfish_cpu_fraction if off[t] and free_rider else 1.0
        queued[t] = not (dropped[t] or tampered[t])
        e_tx[t] = p_tx_w[t] * tx_s[t]
        arrival[t] = t0_s + upload_s[t] + tx_s[t]
        deadline_abs[t] = t0_s + deadline_s[t] - t_bc_s[t]
    return tx_s, e_tx, dropped, tampered, cpu_frac, queued, arrival, deadline_abs


offload_links = compiled(_offload_links)
offload_fate = compiled(_offload_fate)


def _flood_targets(
    cnt: np.ndarray, byzantine: np.ndarray, nbr: np.ndarray, rep: np.ndarray, owner: np.ndarray
) -> tuple:
    """`slot.flood`'s fakes: Byzantine aircraft b of env e (`byzantine` (E, B)) sends `cnt[e, b]`
    fakes to its highest-reputation neighbour (nbr (E, N, K), rep and owner (E, I); the first
    of a tie), if it has one. Returns each fake's env and provider (env-major, the Byzantine
    aircraft in aircraft order) and the fakes per env (E,)."""
    e_n, nb = byzantine.shape
    k = nbr.shape[2]
    n = nbr.shape[1]
    dos = np.zeros((e_n, n), dtype=np.int64)
    for e in range(e_n):
        for b in range(nb):
            dos[e, byzantine[e, b]] = cnt[e, b]
    total = 0
    best = np.full((e_n, n), -1, dtype=np.int64)
    for e in range(e_n):
        for i in range(n):
            if dos[e, i] <= 0:
                continue
            top = -np.inf
            for s in range(k):
                j = nbr[e, i, s]
                if j >= 0 and (best[e, i] < 0 or rep[e, j] > top):
                    top = rep[e, j]
                    best[e, i] = s
            if best[e, i] >= 0:
                total += dos[e, i]
    f_env = np.empty(total, dtype=np.int64)
    f_prov = np.empty(total, dtype=np.int64)
    per_env = np.zeros(e_n, dtype=np.int64)
    f = 0
    for e in range(e_n):
        for i in range(n):
            if dos[e, i] > 0 and best[e, i] >= 0:
                p = owner[e, nbr[e, i, best[e, i]]]
                for _ in range(dos[e, i]):
                    f_env[f] = e
                    f_prov[f] = p
                    f += 1
                per_env[e] += dos[e, i]
    return f_env, f_prov, per_env


flood_targets = compiled(_flood_targets)


def _settle(
    row: np.ndarray,
    cycles: np.ndarray,
    deadline_s: np.ndarray,
    tampered: np.ndarray,
    arrival_s: np.ndarray,
    ok: np.ndarray,
    latency_s: np.ndarray,
    cpu_max_hz: np.ndarray,
    t0_s: float,
    kappa: float,
) -> tuple:
    """`slot.settle` per task (T,): when the requester learns of a failure, the delay and the
    retry's energy κ f² × cycles at its home's full speed."""
    n_t = row.shape[0]
    detect = np.empty(n_t)
    delay = np.empty(n_t)
    e_retry = np.empty(n_t)
    for t in range(n_t):
        f = cpu_max_hz[row[t]]
        detect[t] = arrival_s[t] - t0_s if tampered[t] else deadline_s[t]
        delay[t] = latency_s[t] if ok[t] else detect[t] + cycles[t] / f
        e_retry[t] = 0.0 if ok[t] else kappa * (f * f) * cycles[t]
    return detect, delay, e_retry


def _energy(
    row: np.ndarray,
    e_tx_j: np.ndarray,
    e_comp_j: np.ndarray,
    e_bc_j: np.ndarray,
    e_retry_j: np.ndarray,
    job_env: np.ndarray,
    cpu_local: np.ndarray,
    e_comp_job_j: np.ndarray,
    e_prop_j: np.ndarray,
    n: int,
) -> tuple:
    """`slot.energy`: each task's energy (T,) and each aircraft's (E·N,): its propulsion, then
    what its tasks sent and retried, then what its CPU computed (sums in task and job order)."""
    rows = e_prop_j.shape[0]
    task_e = np.empty(row.shape[0])
    own = np.zeros(rows)
    cpu = np.zeros(rows)
    for t in range(row.shape[0]):
        task_e[t] = e_tx_j[t] + e_comp_j[t] + e_bc_j[t] + e_retry_j[t]
        own[row[t]] += e_tx_j[t] + e_bc_j[t] + e_retry_j[t]
    for k in range(job_env.shape[0]):
        c = cpu_local[k] if cpu_local[k] < n - 1 else n - 1
        cpu[job_env[k] * n + c] += e_comp_job_j[k]
    uav = np.empty(rows)
    for r in range(rows):
        uav[r] = e_prop_j[r] + own[r] + cpu[r]
    return task_e, uav


def _reward(
    row: np.ndarray,
    ok: np.ndarray,
    latency_s: np.ndarray,
    deadline_s: np.ndarray,
    r_prov: np.ndarray,
    offloaded: np.ndarray,
    e_uav_j: np.ndarray,
    fail_delay_factor: float,
    w_d: float,
    delay_ref_s: float,
    w_e: float,
    energy_ref_j: float,
    w_r: float,
) -> tuple:
    """`slot.reward` per aircraft (E·N,): delay cost, trust term (Σ of `r_prov` over the
    offloaded tasks; `r_prov` empty: none) and reward."""
    rows = e_uav_j.shape[0]
    d_cost = np.zeros(rows)
    trust = np.zeros(rows)
    for t in range(row.shape[0]):
        d_cost[row[t]] += latency_s[t] if ok[t] else fail_delay_factor * deadline_s[t]
        if r_prov.shape[0] and offloaded[t]:
            trust[row[t]] += r_prov[t]
    reward = np.empty(rows)
    for r in range(rows):
        reward[r] = -(w_d * d_cost[r] / delay_ref_s + w_e * e_uav_j[r] / energy_ref_j)
        reward[r] += w_r * trust[r]
    return d_cost, trust, reward


settle = compiled(_settle)
energy = compiled(_energy)
reward = compiled(_reward)


def _record(
    accepted: np.ndarray,
    t_env: np.ndarray,
    home: np.ndarray,
    cycles: np.ndarray,
    provider_id: np.ndarray,
    provider_row: np.ndarray,
    f_alloc_hz: np.ndarray,
    p_tx_w: np.ndarray,
    ok: np.ndarray,
    tampered: np.ndarray,
    latency_s: np.ndarray,
    detect_s: np.ndarray,
    q_idx: np.ndarray,
    q_job: np.ndarray,
    on_time: np.ndarray,
    start_s: np.ndarray,
    finish_s: np.ndarray,
    t0_s: float,
) -> tuple:
    """`slot.record`'s fields of the accepted tasks (A,), in task order: the offloads'
    (requester, provider identity, cycles, committed frequency and power, env) and the
    outcomes' (when learnt, ok, deadline met, hash ok, reported service time: 0 where no
    result came back in time)."""
    n_t = accepted.shape[0]
    t_compute = np.zeros(n_t)
    for q in range(q_idx.shape[0]):
        k = q_job[q]
        if on_time[k]:
            t_compute[q_idx[q]] = finish_s[k] - start_s[k]
    m = 0
    for t in range(n_t):
        if accepted[t]:
            m += 1
    req = np.empty(m, dtype=np.int64)
    prov = np.empty(m, dtype=np.int64)
    cyc = np.empty(m)
    f_commit = np.empty(m)
    p_tx = np.empty(m)
    env = np.empty(m, dtype=np.int64)
    time_s = np.empty(m)
    a_ok = np.empty(m, dtype=np.bool_)
    met = np.empty(m, dtype=np.bool_)
    hash_ok = np.empty(m, dtype=np.bool_)
    t_comp = np.empty(m)
    a = 0
    for t in range(n_t):
        if not accepted[t]:
            continue
        r = provider_row[t]
        req[a], prov[a], cyc[a], env[a] = home[t], provider_id[t], cycles[t], t_env[t]
        f_commit[a], p_tx[a] = f_alloc_hz[r], p_tx_w[r]
        time_s[a] = t0_s + latency_s[t] if ok[t] else t0_s + detect_s[t]
        a_ok[a], met[a], hash_ok[a] = ok[t], ok[t] or tampered[t], not tampered[t]
        t_comp[a] = t_compute[t]
        a += 1
    return req, prov, cyc, f_commit, p_tx, env, time_s, a_ok, met, hash_ok, t_comp


record = compiled(_record)


COUNTS = ("tasks", "ok", "offloaded", "to_malicious", "fake_jobs", "held")
"""The per-episode counts of `count`, in its columns' order."""
SUMS = ("delay_sum", "task_energy_sum", "trust_sum", "cycles_done", "offered_cycles")
"""The per-episode sums of `count`, in its columns' order."""


def _count(
    t_env: np.ndarray,
    row: np.ndarray,
    ok: np.ndarray,
    delay_s: np.ndarray,
    task_energy_j: np.ndarray,
    offloaded: np.ndarray,
    provider_row: np.ndarray,
    provider_id: np.ndarray,
    cycles: np.ndarray,
    malicious: np.ndarray,
    rep: np.ndarray,
    n_id: int,
    job_env: np.ndarray,
    on_fleet: np.ndarray,
    cycles_done: np.ndarray,
    fl_env: np.ndarray,
    held: np.ndarray,
    total_counts: np.ndarray,
    total_sums: np.ndarray,
    total_by_req: np.ndarray,
    total_ok_by_req: np.ndarray,
) -> None:
    """`slot.count`'s figures of the slot per episode: the `COUNTS` (E, 6) and `SUMS` (E, 5)
    (each sum in task or job order from 0, as `np.bincount` adds), and the tasks and completed
    tasks of each requester row (E·N,), each added to its episode total `total_*` in place
    (`BatchMetrics.task_totals`: the slot's figure, then the addition, as `+=` of the figure
    adds). `malicious` (E·N,), `rep` (E·I,), `held` (E, N)."""
    e_n, n = held.shape
    counts = np.zeros((e_n, 6), dtype=np.int64)
    sums = np.zeros((e_n, 5))
    by_req = np.zeros(e_n * n, dtype=np.int64)
    ok_by_req = np.zeros(e_n * n, dtype=np.int64)
    for t in range(row.shape[0]):
        e = t_env[t]
        by_req[row[t]] += 1
        counts[e, 0] += 1
        sums[e, 0] += delay_s[t]
        sums[e, 1] += task_energy_j[t]
        sums[e, 4] += cycles[t]
        if ok[t]:
            ok_by_req[row[t]] += 1
            counts[e, 1] += 1
        if offloaded[t]:
            counts[e, 2] += 1
            sums[e, 2] += rep[e * n_id + provider_id[t]]
            if malicious[provider_row[t]]:
                counts[e, 3] += 1
    for f in range(fl_env.shape[0]):
        counts[fl_env[f], 4] += 1
    for k in range(job_env.shape[0]):
        if on_fleet[k]:
            sums[job_env[k], 3] += cycles_done[k]
    for e in range(e_n):
        for i in range(n):
            if held[e, i]:
                counts[e, 5] += 1
    for e in range(e_n):
        for c in range(counts.shape[1]):
            total_counts[e, c] += counts[e, c]
        for c in range(sums.shape[1]):
            total_sums[e, c] += sums[e, c]
    for r in range(e_n * n):
        total_by_req[r] += by_req[r]
        total_ok_by_req[r] += ok_by_req[r]


count = compiled(_count)


def _task_index(counts: np.ndarray) -> tuple:
    """`slot.arrive`'s bookkeeping of the slot's Poisson counts (E, M): per task (T,, env-major,
    each device's tasks in a row) its device and env, and the column of its device among the
    active ones; per active device (A,) its index env·M + device and env; the tasks and the
    active devices per env (E,)."""
    e_n, m = counts.shape
    per_env = np.zeros(e_n, dtype=np.int64)
    act_per_env = np.zeros(e_n, dtype=np.int64)
    for e in range(e_n):
        for d in range(m):
            per_env[e] += counts[e, d]
            if counts[e, d] > 0:
                act_per_env[e] += 1
    n_t, n_a = per_env.sum(), act_per_env.sum()
    device = np.empty(n_t, dtype=np.int64)
    t_env = np.empty(n_t, dtype=np.int64)
    col = np.empty(n_t, dtype=np.int64)
    active = np.empty(n_a, dtype=np.int64)
    act_env = np.empty(n_a, dtype=np.int64)
    t = a = 0
    for e in range(e_n):
        for d in range(m):
            c = counts[e, d]
            if c <= 0:
                continue
            active[a], act_env[a] = e * m + d, e
            for _ in range(c):
                device[t], t_env[t], col[t] = d, e, a
                t += 1
            a += 1
    return device, t_env, col, active, act_env, per_env, act_per_env


def _task_links(
    col: np.ndarray, home_a: np.ndarray, gain_a: np.ndarray, t_env: np.ndarray, n: int
) -> tuple:
    """Each task's home aircraft, row env·N + home and A2G gain (T,), from its active device's
    column `col` into the devices' homes and gains (A,)."""
    n_t = col.shape[0]
    home = np.empty(n_t, dtype=np.int64)
    row = np.empty(n_t, dtype=np.int64)
    gain = np.empty(n_t)
    for t in range(n_t):
        h = home_a[col[t]]
        home[t], row[t], gain[t] = h, t_env[t] * n + h, gain_a[col[t]]
    return home, row, gain


task_index = compiled(_task_index)
task_links = compiled(_task_links)


def _outcome_rows(
    home: np.ndarray,
    row: np.ndarray,
    target: np.ndarray,
    data_bits: np.ndarray,
    density_cpb: np.ndarray,
    deadline_s: np.ndarray,
    q_idx: np.ndarray,
    q_job: np.ndarray,
    cpu_local: np.ndarray,
    e_tx_j: np.ndarray,
    e_bc_j: np.ndarray,
    e_retry_j: np.ndarray,
    e_comp_j: np.ndarray,
    ok: np.ndarray,
    delay_s: np.ndarray,
    slot: int,
    t0_s: float,
) -> np.ndarray:
    """`outcomes.slot_outcome_rows`: the slot's tasks' (T,) outcomes as the mailbox holds them,
    one float64 row per field in `TaskOutcomes`' order (the integers and flags exact): the
    requester's own energy counts the computation only where its own CPU ran the task."""
    n_t = home.shape[0]
    on_home = np.zeros(n_t, dtype=np.bool_)
    for q in range(q_idx.shape[0]):
        t = q_idx[q]
        on_home[t] = cpu_local[q_job[q]] == home[t]
    out = np.empty((10, n_t))
    for t in range(n_t):
        out[0, t] = home[t]
        out[1, t] = slot
        out[2, t] = target[row[t]]
        out[3, t] = data_bits[t]
        out[4, t] = data_bits[t] * density_cpb[t]
        out[5, t] = deadline_s[t]
        out[6, t] = 1.0 if ok[t] else 0.0
        out[7, t] = delay_s[t]
        out[8, t] = e_tx_j[t] + e_bc_j[t] + e_retry_j[t] + (e_comp_j[t] if on_home[t] else 0.0)
        out[9, t] = t0_s + delay_s[t]
    return out


outcome_rows = compiled(_outcome_rows)


def _stale(pos: np.ndarray, seen: np.ndarray, ok: np.ndarray, active: np.ndarray) -> np.ndarray:
    """`slot.Association.of`'s check: the fleets (E, N, 3) that moved since `seen` forget their
    devices' aircraft (`ok` (E, M) cleared, `seen` updated in place); returns the active
    devices (env·M + device, in order) whose aircraft is not known."""
    e_n, m = ok.shape
    for e in range(e_n):
        moved = False
        for i in range(pos.shape[1]):
            for c in range(3):
                if pos[e, i, c] != seen[e, i, c]:
                    moved = True
        if moved:
            ok[e, :] = False
            seen[e] = pos[e]
    n_miss = 0
    for a in range(active.shape[0]):
        if not ok[active[a] // m, active[a] % m]:
            n_miss += 1
    miss = np.empty(n_miss, dtype=np.int64)
    n_miss = 0
    for a in range(active.shape[0]):
        if not ok[active[a] // m, active[a] % m]:
            miss[n_miss] = active[a]
            n_miss += 1
    return miss


stale = compiled(_stale)


def _split_columns(rows: np.ndarray, taken: np.ndarray) -> tuple:
    """The columns of `rows` (F, P) where `taken` (P,), and the others, each in their order
    (row by row: the array is row-major)."""
    n = 0
    for c in range(taken.shape[0]):
        n += taken[c]
    out = np.empty((rows.shape[0], n))
    rest = np.empty((rows.shape[0], taken.shape[0] - n))
    for f in range(rows.shape[0]):
        i = r = 0
        for c in range(taken.shape[0]):
            if taken[c]:
                out[f, i] = rows[f, c]
                i += 1
            else:
                rest[f, r] = rows[f, c]
                r += 1
    return out, rest


split_columns = compiled(_split_columns)


_walk = walk if fifo_walk is None else fifo_walk
fifo = compiled(_fifo)
outcome = compiled(_outcome)
serve = compiled(_serve)
"""The phases' loops compiled (numba), or the Python loops themselves (`SKYFLEET_JIT=0`)."""
