"""Convergence of training runs: episodes (and env steps) to 95% of the plateau, and an SVG plot.

Rewards here are negative costs, so "95% of the plateau" is measured as progress from the start:
with R̄ the moving average (window `window`) of the episode reward, R_0 the mean of the first
`window` episodes and R_∞ the mean of the last `tail` episodes, a run has converged at the first
episode where (R̄ − R_0) / (R_∞ − R_0) ≥ 0.95. A run whose plateau is not above its start has
no convergence point (None).

    python -m skyfleet.brain.convergence RUN_DIR... [--svg docs/figures/convergence.svg] [--json]

numpy only (no plotting dependency): the SVG is written by hand.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import numpy as np


def read_log(run_dir: str | Path) -> dict[str, np.ndarray]:
    with open(Path(run_dir) / "train.csv", newline="") as f:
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


def write_svg(run_dirs: list[str], path: str | Path, window: int = 20, baselines=None) -> None:
    """Moving-average episode reward of each run; optional horizontal baselines {name: value}."""
    logs = [read_log(d) for d in run_dirs]
    curves = [moving_average(g["reward"], window) for g in logs]
    w, h, pad = 640, 360, 50
    n_max = max(len(c) for c in curves)
    lo = (
        min(min(c.min() for c in curves), *(baselines or {}).values())
        if baselines
        else min(c.min() for c in curves)
    )
    hi = (
        max(max(c.max() for c in curves), *(baselines or {}).values())
        if baselines
        else max(c.max() for c in curves)
    )
    span = (hi - lo) or 1.0

    def xy(i: float, v: float) -> tuple[float, float]:
        return pad + (w - 2 * pad) * i / max(n_max - 1, 1), h - pad - (h - 2 * pad) * (
            v - lo
        ) / span

    colors = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e"]
    out = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" '
        'font-family="sans-serif" font-size="12">',
        f'<rect width="{w}" height="{h}" fill="white"/>',
        f'<line x1="{pad}" y1="{h - pad}" x2="{w - pad}" y2="{h - pad}" stroke="black"/>',
        f'<line x1="{pad}" y1="{pad}" x2="{pad}" y2="{h - pad}" stroke="black"/>',
        f'<text x="{w / 2}" y="{h - 12}" text-anchor="middle">episode</text>',
        f'<text x="14" y="{h / 2}" transform="rotate(-90 14 {h / 2})" text-anchor="middle">'
        f"episode reward ({window}-episode moving average)</text>",
        f'<text x="{pad - 4}" y="{pad + 4}" text-anchor="end">{hi:.0f}</text>',
        f'<text x="{pad - 4}" y="{h - pad + 4}" text-anchor="end">{lo:.0f}</text>',
        f'<text x="{w - pad}" y="{h - pad + 16}" text-anchor="end">{n_max}</text>',
    ]
    for k, (c, d) in enumerate(zip(curves, run_dirs, strict=True)):
        pts = " ".join(f"{x:.1f},{y:.1f}" for x, y in (xy(i, v) for i, v in enumerate(c)))
        col = colors[k % len(colors)]
        out.append(f'<polyline fill="none" stroke="{col}" stroke-width="1.5" points="{pts}"/>')
        out.append(
            f'<text x="{w - pad - 4}" y="{pad + 14 * (k + 1)}" fill="{col}" '
            f'text-anchor="end">{Path(d).name}</text>'
        )
    for name, v in (baselines or {}).items():
        _, y = xy(0, v)
        out.append(
            f'<line x1="{pad}" y1="{y:.1f}" x2="{w - pad}" y2="{y:.1f}" stroke="gray" '
            'stroke-dasharray="4 3"/>'
        )
        out.append(f'<text x="{pad + 4}" y="{y - 4:.1f}" fill="gray">{name}</text>')
    out.append("</svg>")
    Path(path).write_text("\n".join(out) + "\n")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="training output directories (with train.csv)")
    ap.add_argument("--window", type=int, default=20)
    ap.add_argument("--tail", type=int, default=50)
    ap.add_argument("--svg", help="write a plot here")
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
    if args.svg:
        base = {b.split("=")[0]: float(b.split("=")[1]) for b in args.baseline}
        write_svg(args.runs, args.svg, args.window, base)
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
