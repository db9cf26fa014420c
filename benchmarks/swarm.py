"""The SIL swarm against the fast path: the same policy, scenario and seeds over the same
simulated time, with the swarm's own cost.

    python benchmarks/swarm.py [--vehicles 20] [--duration 300] [--seeds 1,2,3]
        [--scheme skychain] [--policy bundled] [--set K=V ...] [--speedup K] [--json]

Per seed it runs `Swarm` (N sitl vehicles in lockstep, N agents over the signed dialect, the
medium) and `skyfleet run`'s episode loop for duration / slot_s slots, and prints TCR, share of
offloads to malicious nodes, delay, energy per task and energy per aircraft and slot (the
swarm's propulsion from the vehicles' telemetry speeds) side by side, then mean ± 95 % CI
(t-interval over the seeds) of each and of the difference. Cost per run: wall time, the
speed-up reached (sim s / wall s), CPU seconds of the vehicle processes per vehicle and of the
driver (medium, agents, fleet link) per agent, the lowest setpoint rate and the smallest
separation; with the real chain engine (the scenario's default) consensus messages per block,
whether every honest node's own ledger ended on the chain's head, and what their sync moved.
It prints figures; it asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time

import numpy as np
from scipy import stats

from skyfleet.commands import scheme_from_args
from skyfleet.config import load_scenario
from skyfleet.lacnet.env import LacnetEnv
from skyfleet.lacnet.episode import run_episode
from skyfleet.swarm.driver import Swarm, SwarmSpec

METRICS = ("tcr", "malicious_share", "delay_s", "energy_task_j", "energy_system_per_uav_j")
PER_RUN = (
    "speedup",
    "cpu_per_vehicle_s",
    "cpu_per_agent_s",
    "setpoint_hz_min",
    "consensus_msgs_per_block",
)


def _scheme(name: str, policy: str | None):
    return scheme_from_args(argparse.Namespace(scheme=name, policy=policy))


def _cpu() -> tuple[float, float]:
    me = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime, kids.ru_utime + kids.ru_stime


def one(sc, seed: int, duration: float, scheme: str, policy, speedup) -> dict:
    slots = max(1, round(duration / sc.sim.slot_s))
    cpu0, kids0 = _cpu()
    t0 = time.perf_counter()
    sw = Swarm(SwarmSpec(sc, seed, duration, _scheme(scheme, policy), speedup=speedup)).run()
    wall = time.perf_counter() - t0
    cpu1, kids1 = _cpu()
    fast = run_episode(LacnetEnv(sc, seed=seed), _scheme(scheme, policy), seed, slots=slots)
    n = sc.n_uav
    return {
        "seed": seed,
        "swarm": {k: sw[k] for k in METRICS},
        "fast": {k: fast[k] for k in METRICS},
        "wall_s": wall,
        "loop_wall_s": sw["wall_s"],
        "speedup": slots * sc.sim.slot_s / sw["wall_s"],
        "cpu_per_vehicle_s": (kids1 - kids0) / n,
        "cpu_per_agent_s": (cpu1 - cpu0) / n,
        "setpoint_hz_min": sw["setpoint_hz_min"],
        "min_separation_m": sw["min_separation_m"],
        "dropped_frames": sw["dropped_frames"],
        "blocks": sw.get("blocks", 0),
        "consensus_msgs_per_block": sw.get("consensus_msgs", 0) / max(sw.get("blocks", 0), 1),
        "ledgers_agree": sw["ledgers_agree"],
        "ledger_sync": sw["ledger_sync"],
    }


def ci(xs: list[float]) -> tuple[float, float]:
    a = np.asarray(xs, float)
    if a.size < 2:
        return float(a.mean()), float("nan")
    half = stats.t.ppf(0.975, a.size - 1) * a.std(ddof=1) / np.sqrt(a.size)
    return float(a.mean()), float(half)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--vehicles", type=int, default=20)
    p.add_argument("--duration", type=float, default=300.0)
    p.add_argument("--seeds", default="1,2,3")
    p.add_argument("--scenario", default="baseline")
    p.add_argument("--scheme", default="skychain")
    p.add_argument("--policy", default="bundled", help="'' for a scheme without weights")
    p.add_argument("--set", dest="overrides", action="append", default=[])
    p.add_argument("--speedup", type=float, default=None)
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    sc = load_scenario(a.scenario, [*a.overrides, f"n_uav={a.vehicles}"])
    runs = []
    for s in (int(x) for x in a.seeds.split(",")):
        r = one(sc, s, a.duration, a.scheme, a.policy, a.speedup)
        runs.append(r)
        print(
            f"seed {s}: swarm TCR {r['swarm']['tcr']:.3f} / fast {r['fast']['tcr']:.3f}, "
            f"malicious {r['swarm']['malicious_share']:.2%} / {r['fast']['malicious_share']:.2%}, "
            f"{r['wall_s']:.0f} s wall, {r['speedup']:.2f}x",
            file=sys.stderr,
        )
    summary = {"scenario": sc.name, "vehicles": a.vehicles, "duration_s": a.duration, "runs": runs}
    for k in METRICS:
        summary[k] = {
            "swarm": ci([r["swarm"][k] for r in runs]),
            "fast": ci([r["fast"][k] for r in runs]),
            "diff": ci([r["swarm"][k] - r["fast"][k] for r in runs]),
        }
    for k in PER_RUN:
        summary[k] = ci([r[k] for r in runs])
    summary["min_separation_m"] = min(r["min_separation_m"] for r in runs)
    if a.json:
        print(json.dumps(summary))
        return 0
    print(f"{a.vehicles} vehicles, {a.duration:g} s, seeds {a.seeds} (mean ± 95% CI)")
    for k in METRICS:
        (ms, hs), (mf, hf), (md, hd) = (summary[k][x] for x in ("swarm", "fast", "diff"))
        print(f"  {k:24s} swarm {ms:.4f} ± {hs:.4f}   fast {mf:.4f} ± {hf:.4f}   "
              f"diff {md:+.4f} ± {hd:.4f}")  # fmt: skip
    for k in PER_RUN:
        m, h = summary[k]
        print(f"  {k:16s} {m:.3f} ± {h:.3f}")
    print(f"  min separation   {summary['min_separation_m']:.1f} m")
    agree = sum(r["ledgers_agree"] for r in runs)
    print(f"  node ledgers     honest heads agree in {agree} of {len(runs)} runs")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
