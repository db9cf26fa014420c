"""Fast-path throughput: slots/s and agent-steps/s of the LACNet env for N = 5…25.

Runs the env's array API with a fixed policy (default `greedy`; the policy's own time is
included) on one thread. Also prints the cost per slot divided by N·(M + N) — the size of the
A2G (N×M) and A2A (N×N) channel state — which should stay flat if the cost per slot grows no
faster than N·(M + N).

    python benchmarks/env_throughput.py [--slots 1000] [--scheme greedy] [--no-chain]
                                        [--engine closed_form|pbft] [--json]

The fast-path figure the issue targets is `--no-chain`; `--engine pbft` runs the real SS-PBFT
chain (use fewer slots: it costs tens of ms per block).
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

from skyfleet.brain.schemes import make_scheme  # noqa: E402
from skyfleet.config import load_scenario, replace  # noqa: E402
from skyfleet.lacnet.env import LacnetEnv  # noqa: E402


def measure(
    n: int, slots: int, scheme_name: str, chain: bool, engine: str = "closed_form", repeats: int = 3
) -> dict:
    sc = load_scenario("baseline", [f"n_uav={n}", f"sim.slots={slots}"])
    sc = replace(sc, **{"trust.enabled": chain, "trust.engine": engine})
    env = LacnetEnv(sc, seed=0)
    best = float("inf")
    for r in range(repeats):
        env.reset_arrays(r)
        scheme = make_scheme(scheme_name)
        scheme.reset(env, r)
        t0 = time.perf_counter()
        for _ in range(slots):
            env.step_arrays(*scheme.act(env.observations, env.action_mask))
        best = min(best, time.perf_counter() - t0)
    m = sc.tasks.n_devices
    us_per_slot = best / slots * 1e6
    return {
        "n": n,
        "slots_per_s": slots / best,
        "agent_steps_per_s": slots * n / best,
        "us_per_slot": us_per_slot,
        "ns_per_link": us_per_slot * 1e3 / (n * (m + n)),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--slots", type=int, default=1000)
    p.add_argument("--scheme", default="greedy")
    p.add_argument("--no-chain", action="store_true")
    p.add_argument("--engine", default="closed_form", choices=["closed_form", "pbft"])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    rows = [
        measure(n, a.slots, a.scheme, not a.no_chain, a.engine, a.repeats)
        for n in (5, 10, 15, 20, 25)
    ]
    if a.json:
        print(json.dumps(rows))
        return
    chain = "off" if a.no_chain else f"on ({a.engine})"
    print(f"scheme {a.scheme}, chain {chain}, {a.slots} slots, best of {a.repeats}, one thread")
    print(f"{'N':>3} {'slots/s':>9} {'agent-steps/s':>14} {'us/slot':>8} {'ns per N(M+N)':>14}")
    for r in rows:
        print(
            f"{r['n']:>3} {r['slots_per_s']:>9.0f} {r['agent_steps_per_s']:>14.0f} "
            f"{r['us_per_slot']:>8.0f} {r['ns_per_link']:>14.1f}"
        )


if __name__ == "__main__":
    main()
