"""How fast the chain's reputation isolates each kind of attacker, and what it costs honest nodes.

For each attacker kind — drop (p_drop = 1), tamper (p_tamper = 1), on-off (drops for 10 slots,
behaves for 10), free-riding (selfish: commits its CPU, runs at 10 %) — runs the baseline with
the `random` scheme (trust-agnostic, so every node keeps being asked) on the real chain
(trust.engine = pbft: credibility-weighted contract, commitment audit) and prints:

- interactions to isolate: offloaded tasks a malicious node had received when its reputation
  first fell below the isolation threshold (median and max over the malicious nodes; "never"
  if it did not happen in the run);
- false-positive rate: share of honest nodes whose reputation ever fell below the threshold.

    python benchmarks/reputation_isolation.py [--slots 200] [--threshold 0.3] [--engine pbft]
"""

from __future__ import annotations

import argparse

import numpy as np

from skyfleet.brain.schemes import make_scheme
from skyfleet.config import load_scenario
from skyfleet.lacnet.env import LacnetEnv

ATTACKS = {
    "drop": ["adversary.p_drop=1.0", "adversary.p_tamper=0.0"],
    "tamper": ["adversary.p_drop=0.0", "adversary.p_tamper=1.0"],
    "on-off": [
        "adversary.p_drop=1.0",
        "adversary.p_tamper=0.0",
        "adversary.on_slots=10",
        "adversary.off_slots=10",
    ],
    "free-ride": ["adversary.byzantine_fraction=0.0", "adversary.selfish_fraction=0.1"],
}


def measure(attack: str, slots: int, threshold: float, engine: str, seed: int) -> dict:
    sc = load_scenario(
        "baseline",
        [
            *ATTACKS[attack],
            f"sim.slots={slots}",
            f'trust.engine="{engine}"',
            "adversary.dos_tasks_per_slot=0.0",
            "adversary.sybil_identities=0",
        ],
    )
    env = LacnetEnv(sc, seed=seed)
    env.reset_arrays(seed)
    scheme = make_scheme("random")
    scheme.reset(env, seed)
    n = env.n
    mal = env.adv.malicious
    asked = np.zeros(n, dtype=np.int64)
    isolated_at = np.full(n, -1)
    ever_low = np.zeros(n, dtype=bool)
    for _ in range(slots):
        env.step_arrays(*scheme.act(env.observations, env.action_mask))
        ids = env.last.offload_identity
        asked += np.bincount(ids[ids < n], minlength=n)
        rep = env.chain.score[:n]
        low = rep < threshold
        ever_low |= low
        isolated_at = np.where((isolated_at < 0) & low, asked, isolated_at)
    hits = isolated_at[mal]
    done = hits[hits >= 0]
    return {
        "attack": attack,
        "malicious": int(mal.sum()),
        "isolated": int(done.size),
        "median_interactions": float(np.median(done)) if done.size else None,
        "max_interactions": int(done.max()) if done.size else None,
        "false_positive_rate": float(ever_low[~mal].mean()),
        "final_malicious_max": float(env.chain.score[:n][mal].max()),
        "final_honest_min": float(env.chain.score[:n][~mal].min()),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--slots", type=int, default=200)
    p.add_argument("--threshold", type=float, default=0.3)
    p.add_argument("--engine", default="pbft", choices=["pbft", "closed_form"])
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    print(
        f"baseline, random scheme, {a.slots} slots, engine {a.engine}, isolation below "
        f"R = {a.threshold}, seed {a.seed}"
    )
    print(
        f"{'attack':<10} {'isolated':>8} {'median':>7} {'max':>5} {'FP rate':>8} "
        f"{'max R mal':>9} {'min R honest':>12}"
    )
    for attack in ATTACKS:
        r = measure(attack, a.slots, a.threshold, a.engine, a.seed)
        med = "never" if r["median_interactions"] is None else f"{r['median_interactions']:.0f}"
        mx = "-" if r["max_interactions"] is None else str(r["max_interactions"])
        print(
            f"{attack:<10} {r['isolated']:>3}/{r['malicious']:<4} {med:>7} {mx:>5} "
            f"{r['false_positive_rate']:>8.2f} {r['final_malicious_max']:>9.3f} "
            f"{r['final_honest_min']:>12.3f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
