"""Compiled loops (numba) for the env's sequential recursions and the exact batched env's
per-env draws, with the numpy paths as fallback.

Two recursions of a slot do not vectorise: the FIFO CPUs (each start waits for the previous
end on the same CPU, with abandon, abort and admission fallbacks) and the reputation contract's
ratings (each rating reads the scores the previous one left). In numpy they run as rounds over
all queues at once (`offloading._schedule_rounds`, `ratings.Ratings._rounds`), whose length is
set by the busiest queue, not by the batch; here they are the plain loops, compiled by numba
(`njit`, no fastmath): the same IEEE-754 operations on the same float64 values in the same
order as the Python walk and the numpy rounds, so the same numbers bit for bit
(`tests/test_lacnet_fifo.py`, `tests/test_lacnet_vec.py`). Compiled on first use (about 6 s of
CPU for all the kernels here, with an empty cache) and cached beside this file (numba's
`cache=True`; a read-only install falls back to numba's user-wide cache), so later processes
only load them: importing numba and a batched env's first steps on the cached kernels (the
typed list of generators included) cost about 0.65 s of CPU more than with `SKYFLEET_JIT=0`.

The exact batched env draws each env's own streams (`VecLacnetEnv`, `rng="exact"`): E
Generator calls per kind of draw from Python, or one compiled loop over the E generators
(`draw_*`, numba's Generator methods: numpy's algorithms on the same bit generators, so the
same numbers and the same states after). The generators go in as numba's typed list
(`generators`): about 1 ms to build for 64 generators, once per reset.

`SKYFLEET_JIT=0` in the environment turns the kernels off (the numpy paths run, with the same
numbers); without numba installed they are off too.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from skyfleet.jit import compiler

# -- the FIFO CPUs -------------------------------------------------------------------------


def walk(
    queue: Any,
    cpu: Any,
    arr: Any,
    cyc: Any,
    f: Any,
    dl: Any,
    adm: Any,
    fb_cpu: Any,
    fb_f: Any,
    fb_delay: float,
    busy: Any,
    start: Any,
    finish: Any,
    done: Any,
    declined: Any,
    ha: Any,
    hp: Any,
    hk: Any,
) -> None:
    """`offloading.schedule_fifo`'s walk: the jobs in `queue` order (arrival, CPU, index)
    merged with a binary heap (`ha`, `hp`, `hk`: room for every job) of the declined jobs'
    fallbacks, (arrival there, CPU, job) compared as tuples; `cpu`, `f`, `busy` and the outputs
    `start`, `finish`, `done`, `declined` are written in place. Run as it is on Python lists
    (numba off) or compiled on arrays (`fifo_walk`)."""
    j = len(queue)
    hn = 0
    nxt = 0
    while nxt < j or hn > 0:
        side = hn > 0 and (
            nxt == j or (ha[0], hp[0], hk[0]) < (arr[queue[nxt]], cpu[queue[nxt]], queue[nxt])
        )
        if side:
            a, p, k = ha[0], hp[0], hk[0]
            hn -= 1  # pop: the last entry sifts down from the root
            last = (ha[hn], hp[hn], hk[hn])
            i = 0
            while 2 * i + 1 < hn:
                c = 2 * i + 1
                if c + 1 < hn and (ha[c + 1], hp[c + 1], hk[c + 1]) < (ha[c], hp[c], hk[c]):
                    c += 1
                if not (ha[c], hp[c], hk[c]) < last:
                    break
                ha[i], hp[i], hk[i] = ha[c], hp[c], hk[c]
                i = c
            ha[i], hp[i], hk[i] = last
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
            new = (a + fb_delay, p2, k)  # push: sift up from the end
            i = hn
            hn += 1
            while i > 0 and new < (ha[(i - 1) // 2], hp[(i - 1) // 2], hk[(i - 1) // 2]):
                par = (i - 1) // 2
                ha[i], hp[i], hk[i] = ha[par], hp[par], hk[par]
                i = par
            ha[i], hp[i], hk[i] = new
            continue
        start[k] = s
        if s < dl[k]:
            end = full if full < dl[k] else dl[k]
            finish[k] = full
            done[k] = (end - s) * f[k]
            busy[p] = end
        else:  # cannot start before its deadline: abandoned, CPU untouched
            finish[k] = np.inf


# -- the reputation contract's ratings -----------------------------------------------------


def _rate(
    order: np.ndarray,
    rec: np.ndarray,
    tracks: np.ndarray,
    score: np.ndarray,
    lies: np.ndarray,
    beta_s: float,
    beta_l: float,
    lam: float,
    penalty: float,
    min_weight: float,
    severity: int,
    lie_share: float,
) -> None:
    """`lacnet.ratings.Ratings`' ratings, record after record in `order` (each env's records in
    their order; envs share nothing): `rec` holds the records as the pending rows (env,
    release time, requester, provider, feedback, cycles, service time, committed frequency, …);
    the audit finds a lie where the observed rate cycles / service time (none measured: no lie)
    is below `lie_share` × the committed one (`ratings.audited_lie`). Self-ratings change
    nothing and are skipped. Tracks (E, I, 2) [short, long], the fused scores (E, I), kept
    current, and the lies counted per env (E,) are updated in place."""
    for r in order:
        e, i_r, i_p = int(rec[0, r]), int(rec[2, r]), int(rec[3, r])
        if i_r == i_p:
            continue
        mx = 1e-12  # the accuser's weight: its score over the env's best (the contract's rule)
        for i in range(score.shape[1]):
            if score[e, i] > mx:
                mx = score[e, i]
        w = score[e, i_r] / mx
        bs, bl = w * beta_s, w * beta_l
        s, lv = tracks[e, i_p, 0], tracks[e, i_p, 1]
        t_comp = rec[6, r]
        lie = t_comp > 0 and rec[5, r] / t_comp < lie_share * rec[7, r]
        if lie and w >= min_weight:  # an audited lie: the malicious branch, `severity` times
            lies[e] += 1
            for _ in range(severity):
                s = min(max(s - bs * penalty, 0.0), 1.0)
                lv = min(max((1.0 - bl) * lv + bl * 0.0, 0.0), 1.0)
        else:
            fb = rec[4, r]
            s = min(max((1.0 - bs) * s + bs * fb, 0.0), 1.0)
            lv = min(max((1.0 - bl) * lv + bl * fb, 0.0), 1.0)
        tracks[e, i_p, 0], tracks[e, i_p, 1] = s, lv
        score[e, i_p] = lam * s + (1.0 - lam) * lv


# -- per-env random streams ----------------------------------------------------------------
# numba's Generator methods run numpy's own algorithms on the generator's bit generator and
# advance its state, so a loop over E generators draws, env by env, exactly what E calls of
# the same methods from Python draw (`tests/test_lacnet_vec.py`, exact mode against single envs)


def _draw_poisson(gens: Any, lam: np.ndarray, out: np.ndarray) -> None:
    """out[e, k] = gens[e].poisson(lam[e, k]), each env's row in order."""
    for e in range(len(gens)):
        g = gens[e]
        for k in range(lam.shape[1]):
            out[e, k] = g.poisson(lam[e, k])


def _draw_random(gens: Any, sizes: np.ndarray, out: np.ndarray) -> None:
    """Env e's `random(sizes[e])` into `out` (flat, env-major)."""
    o = 0
    for e in range(len(gens)):
        g = gens[e]
        for k in range(sizes[e]):
            out[o + k] = g.random()
        o += sizes[e]


def _draw_a2a(gens: Any, ex: np.ndarray, u: np.ndarray) -> None:
    """Env e's `standard_exponential(P)` into ex[e], then its `random(P)` into u[e]."""
    for e in range(len(gens)):
        g = gens[e]
        ex[e] = g.standard_exponential(ex.shape[1])
        u[e] = g.random(u.shape[1])


def _draw_a2g(gens: Any, sizes: np.ndarray, uni: np.ndarray, ex: np.ndarray, z: np.ndarray) -> None:
    """Env e's `random((2, n))`, `standard_exponential(n)`, `standard_normal(n)` (n =
    sizes[e]) into its stretch of uni (2, L), ex (L,), z (L,)."""
    o = 0
    for e in range(len(gens)):
        g = gens[e]
        n = sizes[e]
        uni[:, o : o + n] = g.random((2, n))
        ex[o : o + n] = g.standard_exponential(n)
        z[o : o + n] = g.standard_normal(n)
        o += n


_jit = compiler()
fifo_walk: Callable[..., None] | None = None if _jit is None else _jit(walk)
"""The compiled FIFO walk, or None (kernels off)."""
rate: Callable[..., None] | None = None if _jit is None else _jit(_rate)
"""The compiled ratings, or None (kernels off)."""
draw_poisson: Callable[..., None] | None = None if _jit is None else _jit(_draw_poisson)
draw_random: Callable[..., None] | None = None if _jit is None else _jit(_draw_random)
draw_a2a: Callable[..., None] | None = None if _jit is None else _jit(_draw_a2a)
draw_a2g: Callable[..., None] | None = None if _jit is None else _jit(_draw_a2g)
"""The compiled per-env draws, or None (kernels off)."""


def generators(gens: list[np.random.Generator]) -> Any:
    """The generators as the list the compiled draws take (numba's typed List, which refers
    to the same generators), or None with the kernels off."""
    if draw_random is None:
        return None
    from numba import typed

    return typed.List(gens)
