"""What the trajectory part of the action buys: hovering against flying, same seeds.

    python benchmarks/trajectory.py [--seeds 1,2,3,4,5] [--slots 1000] [--scenario baseline]
        [--orbit SPEED,RADIUS] [--policy NAME=PATH ...] [--json]

Rows, each run on every seed with the closed-form chain (`skyfleet run`'s episode loop):

- `greedy hover`: greedy offloading, every aircraft holding its station (`flight.trajectory`
  "velocity", v = 0) — the fixed schemes' flight;
- `greedy orbit`: the same offloading, every aircraft on the fixed orbit SPEED m/s, RADIUS m
  about its station (`flight.trajectory = "orbit"`; default 10 m/s, the speed of least
  propulsion power, on 60 m);
- one row per `--policy NAME=PATH` (bundled, an .npz, a checkpoint or a training directory),
  flown with the trajectory it was trained with.

It prints TCR, share of offloads to malicious nodes, delay, energy per task, energy per
aircraft (`energy_system_per_uav_j`: propulsion + tasks + chain, per aircraft and slot) and
separation holds as mean ± 95 % CI (t over the seeds), and each row's paired difference from
the first row (and, with two policies or more, from the first policy's row).
It prints figures; it asserts nothing.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from skyfleet.brain.policy import PolicyScheme
from skyfleet.brain.schemes.fixed import GreedyScheme
from skyfleet.config import load_scenario, replace
from skyfleet.experiments.stats import mean_ci95
from skyfleet.lacnet.env import LacnetEnv
from skyfleet.lacnet.episode import run_episode

METRICS = (
    "tcr",
    "malicious_share",
    "delay_s",
    "energy_task_j",
    "energy_system_per_uav_j",
    "separation_holds",
)


class OrbitingGreedy(GreedyScheme):
    """Greedy offloading on one fixed orbit (speed, radius) for every aircraft."""

    name = "greedy-orbit"

    def __init__(self, speed_mps: float, radius_m: float) -> None:
        self.orbit = (speed_mps, radius_m)

    def act(self, obs, mask):
        target, control = super().act(obs, mask)
        control = np.array(np.broadcast_to(control, (*obs.shape[:-1], 4)))
        control[..., 0], control[..., 1] = self.orbit
        return target, control


def _run(sc, scheme, seed: int) -> dict:
    env = LacnetEnv(sc, seed=seed)
    out = run_episode(env, scheme, seed)
    return {k: out.get(k) for k in METRICS}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="1,2,3,4,5")
    ap.add_argument("--slots", type=int, default=1000)
    ap.add_argument("--scenario", default="baseline")
    ap.add_argument("--orbit", default="10,60", metavar="SPEED,RADIUS")
    ap.add_argument("--policy", action="append", default=[], metavar="NAME=PATH")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    speed, radius = (float(x) for x in args.orbit.split(","))
    base = load_scenario(args.scenario, [f"sim.slots={args.slots}", 'trust.engine="closed_form"'])
    orbit = replace(base, **{"flight.trajectory": "orbit"})
    orbit_label = f"greedy orbit {speed:g} m/s {radius:g} m"
    rows: dict[str, list[dict]] = {"greedy hover": [], orbit_label: []}
    policies = []
    for spec in args.policy:
        name, _, path = spec.partition("=")
        p = PolicyScheme(path or "bundled", name)
        traj = p.actor.decoding.trajectory
        sc = replace(base, **{"flight.trajectory": traj})
        if not p.uses_chain:
            sc = replace(sc, **{"trust.enabled": False})
        policies.append((f"{name} ({traj})", p, sc))
        rows[f"{name} ({traj})"] = []
    for seed in seeds:
        rows["greedy hover"].append(_run(base, GreedyScheme(), seed))
        rows[orbit_label].append(_run(orbit, OrbitingGreedy(speed, radius), seed))
        for label, p, sc in policies:
            rows[label].append(_run(sc, p, seed))
    first = next(iter(rows.values()))
    ref = rows[policies[0][0]] if len(policies) > 1 else None
    summary: dict = {}
    for label, rs in rows.items():
        summary[label] = {}
        for m in METRICS:
            mean, ci, _ = mean_ci95(r[m] for r in rs)
            dmean, dci, _ = mean_ci95(r[m] - f[m] for r, f in zip(rs, first, strict=True))
            summary[label][m] = {"mean": mean, "ci95": ci, "diff": dmean, "diff_ci95": dci}
            if ref is not None:
                pm, pci, _ = mean_ci95(r[m] - f[m] for r, f in zip(rs, ref, strict=True))
                summary[label][m].update(diff_policy=pm, diff_policy_ci95=pci)
    if args.json:
        print(json.dumps({"seeds": seeds, "slots": args.slots, "rows": summary}, indent=1))
        return 0
    print(f"{args.scenario}, {args.slots} slots, closed-form chain, seeds {seeds}")
    for label, ms in summary.items():
        print(f"\n{label}")
        for m, v in ms.items():
            ci = "n/a" if v["ci95"] is None else f"{v['ci95']:.4g}"
            dci = "n/a" if v["diff_ci95"] is None else f"{v['diff_ci95']:.4g}"
            line = f"  {m:26s} {v['mean']:.4g} ± {ci}   (vs first row: {v['diff']:+.4g} ± {dci}"
            if "diff_policy" in v:
                pci = "n/a" if v["diff_policy_ci95"] is None else f"{v['diff_policy_ci95']:.4g}"
                line += f"; vs the first policy: {v['diff_policy']:+.4g} ± {pci}"
            print(line + ")")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
