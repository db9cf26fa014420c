"""Convergence of training runs: episodes (and env steps) to 95% of the plateau, and a PNG plot.

Rewards here are negative costs, so "95% of the plateau" is measured as progress from the start:
with R̄ the moving average (window `window`) of the episode reward, R_0 the mean of the first
`window` episodes and R_∞ the mean of the last `tail` episodes, a run has converged at the first
episode where (R̄ − R_0) / (R_∞ − R_0) ≥ 0.95. A run whose plateau is not above its start has
no convergence point (None).

    python -m skyfleet.brain.convergence RUN... [--png docs/figures/convergence.png] [--json]

RUN is a training output directory (its `train.csv`) or a training log `.csv` itself. numpy
only; matplotlib is imported when a plot is written.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import numpy as np


def log_path(run: str | Path) -> Path:
    """A run's training log: `run` itself if it is a file, else `run/train.csv`."""
    p = Path(run)
    return p if p.is_file() else p / "train.csv"


def read_log(run: str | Path) -> dict[str, np.ndarray]:
    with open(log_path(run), newline="") as f:
        rows = list(csv.DictReader(f))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def moving_average(x: np.ndarray, window: int) -> np.ndarray:
    c = np.cumsum(np.insert(x, 0, 0.0))
    out = np.empty_like(x)
    for i in range(len(x)):
        lo = max(0, i - window + 1)
        out[i] = (c[i + 1] - c[lo]) / (i + 1 - lo)
    return out


def convergence_point(reward: np.ndarray, window: int = 20, tail: int = 50, level: float = 0.95):
    """(episode index (1-based) or None, start R_0, plateau R_∞)."""
    smooth = moving_average(reward, window)
    r0 = float(reward[:window].mean())
    r_inf = float(reward[-tail:].mean())
    if r_inf <= r0:
        return None, r0, r_inf
    frac = (smooth - r0) / (r_inf - r0)
    hit = np.flatnonzero(frac >= level)
    return (int(hit[0]) + 1 if hit.size else None), r0, r_inf


def summarize(run_dirs: list[str], window: int = 20, tail: int = 50) -> dict:
    runs = []
    for d in run_dirs:
        log = read_log(d)
        ep, r0, r_inf = convergence_point(log["reward"], window, tail)
        steps = None if ep is None else int(log["env_steps"][ep - 1])
        runs.append(
            {
                "run": str(d),
                "episodes": len(log["reward"]),
                "start_reward": r0,
                "plateau_reward": r_inf,
                "episode_95": ep,
                "env_steps_95": steps,
                "plateau_tcr": float(log["tcr"][-tail:].mean()),
                "plateau_malicious_share": float(log["malicious_share"][-tail:].mean()),
                "train_wall_s": float(log["wall_s"].sum()),
            }
        )
    return {"window": window, "tail": tail, "runs": runs}


def write_png(run_dirs: list[str], path: str | Path, window: int = 20, baselines=None) -> None:
    """Moving-average episode reward of each run; optional horizontal baselines {name: value}."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    for d in run_dirs:
        reward = read_log(d)["reward"]
        ax.plot(np.arange(1, len(reward) + 1), moving_average(reward, window), label=_label(d))
    for name, v in (baselines or {}).items():
        ax.axhline(v, color="gray", linestyle="--", linewidth=1)
        ax.annotate(name, (1, v), xytext=(2, 3), textcoords="offset points", color="gray")
    ax.set_xlabel("episode")
    ax.set_ylabel(f"episode reward ({window}-episode moving average)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _label(run: str | Path) -> str:
    p = Path(run)
    return p.stem if p.is_file() else p.name


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "runs", nargs="+", help="training output directories (with train.csv) or training logs"
    )
    ap.add_argument("--window", type=int, default=20)
    ap.add_argument("--tail", type=int, default=50)
    ap.add_argument("--png", help="write a plot here (PNG)")
    ap.add_argument(
        "--baseline",
        action="append",
        default=[],
        metavar="NAME=REWARD",
        help="horizontal reference line (repeatable)",
    )
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    s = summarize(args.runs, args.window, args.tail)
    if args.png:
        base = {b.split("=")[0]: float(b.split("=")[1]) for b in args.baseline}
        write_png(args.runs, args.png, args.window, base)
    if args.json:
        print(json.dumps(s))
    else:
        for r in s["runs"]:
            print(
                f"{r['run']}: start {r['start_reward']:.1f} plateau {r['plateau_reward']:.1f}  "
                f"95% at episode {r['episode_95']} ({r['env_steps_95']} env steps)  "
                f"plateau tcr {r['plateau_tcr']:.3f} malicious {r['plateau_malicious_share']:.3f}  "
                f"train {r['train_wall_s'] / 60:.1f} min"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
