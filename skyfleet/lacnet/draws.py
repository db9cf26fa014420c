"""The random draws of a slot for E episodes at once (E ≥ 1): what `lacnet.slot` draws from.

An episode has four streams (`world.Streams`: tasks, channels, provider behaviour, DoS). Two
modes:

- exact (`SlotDraws.exact`): every env keeps its own four generators and each draw is made env
  by env from them, in the order the phases ask, so env e of a batch draws exactly what the
  same episode draws alone (E = 1 is the single env). Each kind of draw runs in one compiled
  loop over the envs' generators (`kernels.draw_*`: numba runs numpy's own algorithms on each
  generator's bit generator and advances it, so the same numbers as the Python calls, which
  run with the kernels off, and for one env, where a call from Python costs less).
- batched (`SlotDraws.batched`): one generator per kind for the whole batch, one call per draw.
  Each env sees a different but equally distributed draw; the A2A fading's uniform phase is
  drawn and its cosine taken in float32 (a 2^-24 grid, below anything a fading statistic can
  resolve), five times cheaper than in float64.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from skyfleet.config import TaskConfig
from skyfleet.jit import compiled
from skyfleet.lacnet import kernels


def _scaled_tasks(u: np.ndarray, sizes: np.ndarray, lo: np.ndarray, span: np.ndarray) -> tuple:
    """(D, C, T^max) of the tasks from `u`: `sizes[b]` tasks in block b, whose 3·sizes[b]
    uniforms are its tasks' D, then their C, then their T^max, each lo + (hi − lo)·u as
    `uniform` scales it."""
    tot = sizes.sum()
    out = (np.empty(tot), np.empty(tot), np.empty(tot))
    o = t = 0
    for b in range(sizes.shape[0]):
        n = sizes[b]
        for i in range(n):
            for f in range(3):
                out[f][t + i] = lo[f] + span[f] * u[o + f * n + i]
        o += 3 * n
        t += n
    return out


scaled_tasks = compiled(_scaled_tasks)
"""`_scaled_tasks` compiled (numba), or the Python loop itself where `SKYFLEET_JIT=0`."""


@functools.cache
def _task_bounds(tc: TaskConfig) -> tuple[np.ndarray, np.ndarray]:
    """The (D, C, T^max) ranges' low ends and spans (hi − lo) of a task config (per config)."""
    lo = np.array([tc.data_min_bits, tc.density_min_cycles_per_bit, tc.deadline_min_s])
    hi = np.array([tc.data_max_bits, tc.density_max_cycles_per_bit, tc.deadline_max_s])
    return lo, hi - lo


class SlotDraws:
    """The four kinds of draw of E envs (see the module docstring)."""

    def __init__(self, kinds: list[list[np.random.Generator]], batched: bool) -> None:
        self.task, self.chan, self.beh, self.dos = kinds
        self.batched = batched
        # the same generators as the compiled draws take them (None: kernels off)
        self._typed = {} if batched else {id(x): kernels.generators(x) for x in kinds}

    @classmethod
    def exact(cls, streams: list) -> SlotDraws:
        """Each env's own `world.Streams`."""
        return cls(
            [
                [s.tasks for s in streams],
                [s.channel for s in streams],
                [s.behaviour for s in streams],
                [s.dos for s in streams],
            ],
            False,
        )

    @classmethod
    def batched_from(cls, seeds: list[int]) -> SlotDraws:
        """One stream per kind for the batch of episodes `seeds`."""
        ss = np.random.SeedSequence([*seeds, 0xBA7C4]).spawn(4)
        return cls([[np.random.default_rng(s)] for s in ss], True)

    def _typed_of(self, gens: list) -> object | None:
        return self._typed.get(id(gens))

    def random(self, gens: list, sizes: np.ndarray) -> np.ndarray:
        """One flat array of `sizes[e]` uniforms per env, env-major."""
        sizes = np.asarray(sizes, dtype=np.int64)
        tot = int(np.add.reduce(sizes))  # (`sum`'s reduction without its Python wrapper)
        if len(gens) == 1:  # batched, or one env (whose own generator it is)
            return gens[0].random(tot)
        typed, draw = self._typed_of(gens), kernels.draw_random
        if typed is not None and draw is not None:
            out = np.empty(tot)
            draw(typed, sizes, out)
            return out
        return np.concatenate([g.random(s) for g, s in zip(gens, sizes.tolist(), strict=True)])

    def poisson(self, gens: list, lam: np.ndarray) -> np.ndarray:
        """(E, X) Poisson counts of rates `lam` (E, X)."""
        if self.batched:
            return gens[0].poisson(lam)
        typed, draw = self._typed_of(gens), kernels.draw_poisson
        if typed is not None and draw is not None:
            out = np.empty(lam.shape, dtype=np.int64)
            draw(typed, np.ascontiguousarray(lam, dtype=np.float64), out)
            return out
        return np.stack([g.poisson(r) for g, r in zip(gens, lam, strict=True)])

    def tasks(
        self, gens: list, sizes: np.ndarray, tc: TaskConfig
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(D bits, C cycles/bit, T^max s) of `sizes[e]` tasks per env, flat, env-major
        (`tasks.draw_tasks`): its three `uniform(lo, hi, n)` calls are one `random(3n)` per
        stream, scaled as `uniform` does (lo + (hi - lo)·u: the same numbers)."""
        sizes = np.asarray(sizes, dtype=np.int64)
        lo, span = _task_bounds(tc)
        if len(gens) == 1:  # batched, or one env: three blocks of `tot` uniforms in a row
            tot = np.add.reduce(sizes, keepdims=True)
            return scaled_tasks(gens[0].random(3 * int(tot[0])), tot, lo, span)
        return scaled_tasks(self.random(gens, 3 * sizes), sizes, lo, span)

    def a2a(self, e: int, p: int) -> tuple[np.ndarray, np.ndarray]:
        """(E, P) Exp(1) draws and cosines of the U(0, 2π) phases of every env's A2A pairs."""
        g = self.chan
        if self.batched:
            ex = g[0].standard_exponential((e, p))
            u32 = g[0].random((e, p), dtype=np.float32)
            return ex, np.cos(np.float32(2.0 * math.pi) * u32).astype(np.float64)
        ex = np.empty((e, p))
        u = np.empty((e, p))
        typed, draw = self._typed_of(g), kernels.draw_a2a
        if typed is not None and draw is not None and e > 1:
            draw(typed, ex, u)
        else:
            for i, gi in enumerate(g):
                ex[i] = gi.standard_exponential(p)
                u[i] = gi.random(p)
        return ex, np.cos((2.0 * math.pi) * u)

    def a2g(self, sizes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Uniforms (2, L), Exp(1) (L,) and N(0, 1) (L,) of `sizes[e]` A2G links per env (what
        `A2GChannel.sample_pairs` draws), env-major."""
        g = self.chan
        lt = int(np.add.reduce(sizes))
        if len(g) == 1:  # batched, or one env
            return g[0].random((2, lt)), g[0].standard_exponential(lt), g[0].standard_normal(lt)
        typed, draw = self._typed_of(g), kernels.draw_a2g
        if typed is not None and draw is not None:
            uni, ex, z = np.empty((2, lt)), np.empty(lt), np.empty(lt)
            draw(typed, np.asarray(sizes, dtype=np.int64), uni, ex, z)
            return uni, ex, z
        parts = [
            (gi.random((2, s)), gi.standard_exponential(s), gi.standard_normal(s))
            for gi, s in zip(g, np.asarray(sizes).tolist(), strict=True)
        ]
        return (
            np.concatenate([p[0] for p in parts], axis=1),
            np.concatenate([p[1] for p in parts]),
            np.concatenate([p[2] for p in parts]),
        )
