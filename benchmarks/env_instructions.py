"""Instructions per slot of the fast-path env — a figure the machine's load cannot move.

Runs `SLOTS` slots of the baseline env (N = 20, greedy, no chain, seed 1) and nothing else, so
two runs under callgrind differ by exactly the slots' work:

    valgrind --tool=callgrind python benchmarks/env_instructions.py 0     # imports and reset
    valgrind --tool=callgrind python benchmarks/env_instructions.py 300
    # (instructions of the second − of the first) / 300 = instructions per slot

A second argument `pbft` runs the real SS-PBFT chain instead of no chain (`python
benchmarks/env_instructions.py 40 pbft`: 40 slots are 50 block intervals). `--num-envs E` runs
the batched env (`skyfleet.lacnet.vec`, no chain) instead, E envs per step (`--rng
exact|batched`); divide by SLOTS·E for instructions per env-slot. Run both on two trees (e.g.
`git worktree add`) to compare code paths.
"""

from __future__ import annotations

import argparse

from skyfleet.brain.schemes import make_scheme
from skyfleet.config import load_scenario, replace
from skyfleet.lacnet.env import LacnetEnv


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("slots", type=int, nargs="?", default=300)
    p.add_argument("engine", nargs="?", choices=["pbft", "closed_form"], help="default: no chain")
    p.add_argument("--num-envs", type=int, default=0, help="0: the single env")
    p.add_argument("--rng", default="exact", choices=["exact", "batched"])
    p.add_argument("--scheme", default="greedy")
    a = p.parse_args()
    chain = {"trust.enabled": False} if a.engine is None else {"trust.engine": a.engine}
    sc = replace(load_scenario("baseline"), **chain)
    if a.num_envs:
        from skyfleet.lacnet.vec import VecLacnetEnv

        env = VecLacnetEnv(sc, a.num_envs, seed=1, rng=a.rng)
    else:
        env = LacnetEnv(sc, seed=1)
    env.reset_arrays(1)
    scheme = make_scheme(a.scheme)
    scheme.reset(env, 1)
    for _ in range(a.slots):
        env.step_arrays(*scheme.act(env.observations, env.action_mask))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
