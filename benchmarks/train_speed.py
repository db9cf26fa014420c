"""Time to 95% of the plateau of the `train_baseline` recipe, per seed, with the held-out TCR.

Each seed trains `--episodes` episodes of `skyfleet train --scenario train_baseline` (plus
`--set` overrides) in this process, records each episode's wall time and this process's CPU
time (`time.process_time`: on a shared machine, the one-core time the run would take alone),
finds the episode where the run reached 95% of its plateau (`skyfleet.brain.convergence`) and
sums both times up to it; then evaluates the trained actor held out, as `skyfleet eval
--policy DIR --scenario baseline --set trust.engine=closed_form --episodes 3` does. Prints
per seed and mean ± 95% CI (Student t over the seeds); the load average at start and end.

    taskset -c 1 python benchmarks/train_speed.py --seeds 0 1 2 --out runs/speed
        [--set brain.update_every=8] [--reference] [--episodes 300] [--eval-episodes 3]
        [--against brain.update_every=4 --against brain.num_envs=1 ...]
    taskset -c 1 python benchmarks/train_speed.py --compare-log docs/figures/convergence_seed0.csv
        [--episodes 30]   # both update paths, row for row against a recorded log (seed 0)

`--reference` trains on the learner's reference path (`TrainConfig.reference_update`).
`--against KEY=VALUE` (repeatable) trains each seed a second time, right after, with those
values over `--set` — e.g. the recipe before its speed-up, `--against brain.update_every=4
--against brain.num_envs=1 --against brain.critic_warmup=500` — and reports the ratios of its
times to this path's (wall and CPU, for all episodes and to 95 %), per seed and mean ± 95 % CI.
`--compare-log` trains seed 0 on both paths and reports, for each, the first episode whose
log row (wall time removed) differs from the recorded one — the check `benchmarks/golden.py`
makes with the default path only.

Figures, not asserts: wall times depend on what else runs on the machine.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

RECIPE = "train_baseline"


def train(seed: int, episodes: int, sets: list[str], reference: bool, out: Path) -> dict:
    """One training run; per-episode wall and CPU seconds; the convergence point."""
    from skyfleet.brain.convergence import convergence_point
    from skyfleet.brain.training import TrainConfig, Trainer
    from skyfleet.config import load_scenario

    sc = load_scenario(RECIPE, sets)
    cfg = TrainConfig(episodes=episodes, seed=seed, reference_update=reference)
    cpu: list[float] = []
    tr = Trainer(sc, cfg, out)
    c0 = time.process_time()
    tr.run(progress=lambda row: cpu.append(time.process_time() - c0))
    reward = np.array([r["reward"] for r in tr.rows])
    wall = np.cumsum([r["wall_s"] for r in tr.rows])
    ep, r0, r_inf = convergence_point(reward)
    return {
        "seed": seed,
        "episodes": episodes,
        "env_steps": tr.env_steps,
        "updates": tr.learner.updates,
        "start_reward": r0,
        "plateau_reward": r_inf,
        "episode_95": ep,
        "env_steps_95": None if ep is None else int(tr.rows[ep - 1]["env_steps"]),
        "updates_95": None if ep is None else int(tr.rows[ep - 1]["updates"]),
        "wall_s_95": None if ep is None else float(wall[ep - 1]),
        "cpu_s_95": None if ep is None else float(cpu[ep - 1]),
        "wall_s": float(wall[-1]),
        "cpu_s": float(cpu[-1]),
        "plateau_tcr": float(np.mean([r["tcr"] for r in tr.rows[-50:]])),
    }


def held_out(run_dir: Path, episodes: int) -> dict:
    """`skyfleet eval --policy run_dir --scenario baseline --set trust.engine=closed_form`."""
    cmd = [sys.executable, "-m", "skyfleet", "eval", "--policy", str(run_dir)]
    cmd += ["--scenario", "baseline", "--set", "trust.engine=closed_form"]
    cmd += ["--episodes", str(episodes), "--json"]
    m = json.loads(subprocess.run(cmd, capture_output=True, text=True, check=True).stdout)
    return {k: m[k] for k in ("tcr", "malicious_share", "delay_s", "energy_task_j")}


def compare_log(log: Path, episodes: int) -> dict:
    """Per path, seed 0 against `log`: None when every row is equal, else the first differing
    episode, its differing columns, and how many rows differ (in all, and in more than the
    critic loss)."""
    from golden import _rows as log_rows  # the row reader of benchmarks/golden.py

    want = log_rows(log, episodes)
    out = {}
    for reference in (True, False):
        with tempfile.TemporaryDirectory() as d:
            train(0, episodes, [], reference, Path(d))
            have = log_rows(Path(d) / "train.csv", episodes)
        bad = [(w, h) for w, h in zip(want, have, strict=True) if w != h]
        first = None
        if bad:
            w, h = bad[0]
            cols = [k for k in w if w[k] != h.get(k)]
            rows_differ = sum(
                1 for a, b in bad if any(a[k] != b[k] for k in a if k != "critic_loss")
            )
            first = {"episode": int(w["episode"]), "columns": cols, "rows_differing": len(bad)}
            first["rows_differing_beyond_critic_loss"] = rows_differ
        out["reference" if reference else "default"] = first
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--episodes", type=int, default=None, help="default 300 (30 with a log)")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--reference", action="store_true", help="the learner's reference path")
    ap.add_argument("--eval-episodes", type=int, default=3)
    ap.add_argument("--out", help="keep the runs here (default: a temporary directory)")
    ap.add_argument(
        "--against",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="also train each seed with these values over --set (the path to compare with), "
        "right after it, and print the ratios",
    )
    ap.add_argument("--compare-log", type=Path, metavar="CSV")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    load0 = os.getloadavg()
    if args.compare_log is not None:
        res = compare_log(args.compare_log, args.episodes or 30)
        res["load_avg"] = [load0, os.getloadavg()]
        print(json.dumps(res))
        return
    from skyfleet.experiments.stats import mean_ci95

    root = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="train_speed_"))

    def run(seed: int, sets: list[str], d: Path) -> dict:
        r = train(seed, args.episodes or 300, sets, args.reference, d)
        r.update({f"eval_{k}": v for k, v in held_out(d, args.eval_episodes).items()})
        r["load_avg_end"] = os.getloadavg()
        return r

    runs = []
    for seed in args.seeds:
        r = run(seed, args.sets, root / f"seed{seed}")
        if args.against:  # the same seed on the other path, right after (the same load)
            b = run(seed, [*args.sets, *args.against], root / "against" / f"seed{seed}")
            r["against"] = b
            for k in ("wall_s", "cpu_s", "wall_s_95", "cpu_s_95"):
                r[f"ratio_{k}"] = None if not (b[k] and r[k]) else b[k] / r[k]
        runs.append(r)
        if not args.json:
            print(json.dumps(r), flush=True)
    keys = ("episode_95", "env_steps_95", "wall_s_95", "cpu_s_95", "eval_tcr", "plateau_tcr")
    if args.against:
        keys += ("ratio_wall_s", "ratio_cpu_s", "ratio_wall_s_95", "ratio_cpu_s_95")
    summary = {k: mean_ci95(r[k] for r in runs)[:2] for k in keys}
    out = {"sets": args.sets, "reference": args.reference, "runs": runs, "mean_ci95": summary}
    out["load_avg"] = [load0, os.getloadavg()]
    if args.json:
        print(json.dumps(out))
        return
    print(f"train_baseline {' '.join(args.sets)}{' (reference path)' if args.reference else ''}")
    if args.against:
        print(f"ratios: the path with {' '.join(args.against)} over this one, seed by seed")
    print("seed  ep95  steps95  wall95 s  cpu95 s  held-out TCR")
    for r in runs:
        print(
            f"{r['seed']:4d}  {r['episode_95']!s:>4}  {r['env_steps_95']!s:>7}  "
            f"{r['wall_s_95'] or float('nan'):8.1f}  {r['cpu_s_95'] or float('nan'):7.1f}  "
            f"{r['eval_tcr']:.3f}"
        )
    for k, (m, h) in summary.items():
        print(f"  {k}: {m} ± {h}")
    print(f"load average (1, 5, 15 min) at start {load0}, at end {out['load_avg'][1]}")


if __name__ == "__main__":
    main()
