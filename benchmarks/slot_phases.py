"""Where a slot's time goes: µs per slot of each phase of `skyfleet.lacnet.slot`, for the single
env (E = 1) and the batched env (E > 1), N aircraft, a fixed policy (default `greedy`).

Each phase function of the slot module is wrapped in a timer for the run (the slot's `step`
and `look` call them by their module names, so the wrappers see every call); `look` and
`step` are timed whole as well, and `rest` is the env's own time outside them (its state
updates, the outcome mailbox, the slot record). The policy's time is not counted. Times are
wall time per env step (per batch step for E > 1), the best of `--repeats` runs.

    python benchmarks/slot_phases.py [--n 20] [--num-envs 1,64] [--slots 600] [--repeats 3]
                                     [--rng exact|batched] [--chain] [--json]
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import functools  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from collections import defaultdict  # noqa: E402

from skyfleet.brain.schemes import make_scheme  # noqa: E402
from skyfleet.config import load_scenario, replace  # noqa: E402
from skyfleet.lacnet import slot  # noqa: E402
from skyfleet.lacnet.env import LacnetEnv  # noqa: E402
from skyfleet.lacnet.vec import VecLacnetEnv  # noqa: E402

LOOK = ("draw_links", "arrive", "neighbours", "batch_summary", "fleet_table", "observe")
STEP = (
    "decide", "offload", "flood", "serve", "settle", "record", "forge", "fly", "energy",
    "reward", "count", "chain_tick",
)  # fmt: skip


def _timed(fn, acc: dict, key: str):
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        t0 = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            acc[key] += time.perf_counter() - t0

    return wrapper


def profile(n: int, num_envs: int, slots: int, rng: str, chain: bool, scheme_name: str) -> dict:
    """µs per env step of each phase over `slots` steps (one run)."""
    sc = load_scenario("baseline", [f"n_uav={n}", f"sim.slots={slots + 1}"])
    sc = replace(sc, **{"trust.enabled": chain, "trust.engine": "closed_form"})
    env = LacnetEnv(sc, seed=0) if num_envs == 1 else VecLacnetEnv(sc, num_envs, seed=0, rng=rng)
    acc: dict[str, float] = defaultdict(float)
    saved = {name: getattr(slot, name) for name in (*LOOK, *STEP, "look", "step")}
    try:
        for name, fn in saved.items():
            setattr(slot, name, _timed(fn, acc, name))
        env.reset_arrays(0)
        scheme = make_scheme(scheme_name)
        scheme.reset(env, 0)
        acc.clear()
        total = 0.0
        for _ in range(slots):
            target, control = scheme.act(env.observations, env.action_mask)
            t0 = time.perf_counter()
            env.step_arrays(target, control)
            total += time.perf_counter() - t0
    finally:
        for name, fn in saved.items():
            setattr(slot, name, fn)
    per = {k: v / slots * 1e6 for k, v in acc.items()}
    per["total"] = total / slots * 1e6
    per["rest"] = per["total"] - per.get("look", 0.0) - per.get("step", 0.0)
    return per


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=20)
    p.add_argument("--num-envs", default="1,64")
    p.add_argument("--slots", type=int, default=600)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--rng", default="exact", choices=["exact", "batched"])
    p.add_argument("--chain", action="store_true", help="the closed form (default: no chain)")
    p.add_argument("--scheme", default="greedy")
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    cols = {}
    for e in (int(x) for x in a.num_envs.split(",")):
        slots = a.slots if e == 1 else max(a.slots // e * 4, 20)
        runs = [profile(a.n, e, slots, a.rng, a.chain, a.scheme) for _ in range(a.repeats)]
        cols[e] = {k: min(r.get(k, 0.0) for r in runs) for k in runs[0]}
    if a.json:
        print(json.dumps(cols))
        return
    head = " | ".join(f"E = {e}: µs/step | share" for e in cols)
    print(f"| phase | {head} |")
    print("|---|" + "---|---|" * len(cols))
    for k in (*LOOK, "look", *STEP, "step", "rest", "total"):
        cells = " | ".join(
            f"{c.get(k, 0.0):,.1f} | {c.get(k, 0.0) / c['total']:.0%}" for c in cols.values()
        )
        print(f"| {k} | {cells} |")


if __name__ == "__main__":
    main()
