"""Adversarial schedules of the SS-PBFT replica (skyfleet.trust.twins): how many are unsafe
with up to f Byzantine replicas, and with f + 1 (the negative control).

    python benchmarks/schedule_checker.py --schedules 20000 --first-seed 1000000
"""

from __future__ import annotations

import argparse
import json
import time

from skyfleet.trust.twins import run_many


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--schedules", type=int, default=2000)
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--control", type=int, default=200, help="schedules with f + 1 Byzantine")
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    t0 = time.perf_counter()
    safe = run_many(a.schedules, first_seed=a.first_seed)
    t1 = time.perf_counter()
    control = run_many(a.control, first_seed=a.first_seed, extra_byzantine=1)
    t2 = time.perf_counter()
    out = {
        "le_f": {**safe, "wall_s": round(t1 - t0, 1)},
        "f_plus_1": {**control, "wall_s": round(t2 - t1, 1)},
    }
    if a.json:
        print(json.dumps(out))
        return
    for name, r in (("<= f Byzantine", out["le_f"]), ("f + 1 Byzantine", out["f_plus_1"])):
        print(
            f"{name:16s} {r['schedules']:6d} schedules  unsafe {r['unsafe']:5d}  "
            f"honest decisions {r['decisions']:7d}  replays {r['replays']:8d}  "
            f"{r['wall_s']:.0f} s  first unsafe {r['first_unsafe']}"
        )


if __name__ == "__main__":
    main()
