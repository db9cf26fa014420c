"""Instructions per slot of the fast-path env — a figure the machine's load cannot move.

Runs `SLOTS` slots of the baseline env (N = 20, greedy, no chain, seed 1) and nothing else, so
two runs under callgrind differ by exactly the slots' work:

    valgrind --tool=callgrind python benchmarks/env_instructions.py 0     # imports and reset
    valgrind --tool=callgrind python benchmarks/env_instructions.py 300
    # (instructions of the second − of the first) / 300 = instructions per slot

Run both on two trees (e.g. `git worktree add`) to compare code paths. A second argument
`pbft` runs the real SS-PBFT chain instead of no chain (`python benchmarks/env_instructions.py
40 pbft`: 40 slots are 50 block intervals).
"""

from __future__ import annotations

import sys

from skyfleet.brain.schemes import make_scheme
from skyfleet.config import load_scenario, replace
from skyfleet.lacnet.env import LacnetEnv


def main() -> int:
    slots = int(sys.argv[1]) if len(sys.argv) > 1 else 300
    engine = sys.argv[2] if len(sys.argv) > 2 else None
    chain = {"trust.enabled": False} if engine is None else {"trust.engine": engine}
    sc = replace(load_scenario("baseline"), **chain)
    env = LacnetEnv(sc, seed=1)
    env.reset_arrays(1)
    scheme = make_scheme("greedy")
    scheme.reset(env, 1)
    for _ in range(slots):
        env.step_arrays(*scheme.act(env.observations, env.action_mask))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
