"""What `skyfleet experiment convergence` writes (`outputs.write_all` writes the files): the
training logs of every (scheme, seed) as one CSV, per scheme the curve's mean and 95 % band
over seeds and the convergence figures (episode at 95 % of the plateau, start and plateau
reward, plateau TCR and malicious share) as mean ± 95 % CI, a markdown table, a PNG plot
(matplotlib, imported here only) and the JSON summary that `--json` prints.

A run's curve is the moving average of its episode rewards (`brain.convergence`); the band is
the t-interval of the seeds' moving averages at each episode. The window and the plateau's
tail scale with the run's length (`windows`): 20 and 50 episodes for the recipe's 300.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from skyfleet.brain.convergence import convergence_point, moving_average
from skyfleet.experiments.jobs import Plan
from skyfleet.experiments.stats import mean_ci95

CURVES = {"reward": "episode reward (moving average)", "tcr": "task completion rate (m.a.)"}
"""The plotted training-log columns and their axis labels."""

RUN_FIGURES = (
    "episode_95",
    "start_reward",
    "plateau_reward",
    "plateau_tcr",
    "plateau_malicious_share",
)
"""Per-run figures summed up over the seeds (`run_figures`)."""

FORMATS = {"episode_95": "{:.0f}", "plateau_malicious_share": "{:.4f}", "plateau_tcr": "{:.3f}"}


def windows(episodes: int) -> tuple[int, int]:
    """(moving-average window, plateau tail) for runs of `episodes` episodes: E/15 and E/6,
    at least 2 — the recipe's 300 give convergence.py's defaults 20 and 50."""
    return max(2, episodes // 15), max(2, episodes // 6)


def run_figures(curve: list[dict[str, Any]], window: int, tail: int) -> dict[str, Any]:
    """One run's figures: episode at 95 % of the plateau (None: not converged), start and
    plateau reward, plateau TCR and malicious share (means of the last `tail` episodes)."""
    reward = np.array([r["reward"] for r in curve], dtype=np.float64)
    ep, r0, r_inf = convergence_point(reward, window, tail)
    return {
        "episode_95": ep,
        "start_reward": r0,
        "plateau_reward": r_inf,
        "plateau_tcr": float(np.mean([r["tcr"] for r in curve[-tail:]])),
        "plateau_malicious_share": float(np.mean([r["malicious_share"] for r in curve[-tail:]])),
    }


def _band(curves: list[np.ndarray]) -> dict[str, list[float | None]]:
    """Per episode, mean and 95 % half-width over the seeds' curves."""
    per = [mean_ci95(col) for col in np.array(curves).T]
    return {"mean": [m for m, _, _ in per], "ci95": [c for _, c, _ in per]}


def summary(plan: Plan, rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The JSON summary (measured numbers only, no wall times): per scheme the mean ± ci95 of
    each run figure (`episode_95` over the runs that converged, with `converged` = how many
    of them did) and the curves' mean and ci95 per episode."""
    episodes = plan.jobs[0].episodes if plan.jobs else 0
    window, tail = windows(episodes)
    out: dict[str, Any] = {}
    for name in plan.schemes:
        runs = [r for r in rows if r["scheme"] == name and r["status"] == "ok"]
        figs = [run_figures(r["curve"], window, tail) for r in runs]
        s: dict[str, Any] = {}
        for k in RUN_FIGURES:
            mean, ci, n = mean_ci95(f[k] for f in figs)
            s[k] = {"mean": mean, "ci95": ci}
        s["converged"] = sum(f["episode_95"] is not None for f in figs)
        s["runs"] = len(figs)
        s["curve"] = {
            k: _band([moving_average(np.array([e[k] for e in r["curve"]]), window) for r in runs])
            for k in CURVES
        }
        out[name] = s
    sc = plan.jobs[0].scenario if plan.jobs else None
    return {
        "experiment": plan.experiment,
        "scenario": plan.scenario,
        "seeds": plan.seeds,
        "quick": plan.quick,
        "episodes": episodes,
        "episode_slots": sc.sim.slots if sc else None,
        "window": window,
        "tail": tail,
        "schemes": out,
    }


def _cell(key: str, s: dict[str, Any]) -> str:
    fmt = FORMATS.get(key, "{:.1f}")
    if s["mean"] is None:
        return "n/a"
    ci = "n/a" if s["ci95"] is None else fmt.format(s["ci95"])
    return f"{fmt.format(s['mean'])} ± {ci}"


def markdown(plan: Plan, summ: dict[str, Any], command: str, rows: list[dict[str, Any]]) -> str:
    """The table: one row per scheme, each figure mean ± 95 % CI half-width over the seeds."""
    trust_term = {
        j.scheme: j.scenario.trust.enabled and j.scenario.reward.w_r > 0 for j in plan.jobs
    }
    chain = {j.scheme: "on" if j.scenario.trust.enabled else "off" for j in plan.jobs}
    wall = sum(r.get("train_wall_s", 0.0) for r in rows)
    lines = [
        f"# skyfleet experiment convergence: {plan.scenario}",
        "",
        f"Command: `{command}`",
        "",
        f"Seeds {plan.seeds[0]}-{plan.seeds[-1]} ({len(plan.seeds)}); {summ['episodes']} "
        f"training episodes of {summ['episode_slots']} slots per run "
        f"({'quick profile: shortened warm-ups and annealing' if plan.quick else 'the recipe'}); "
        f"moving average over {summ['window']} episodes, plateau = the last {summ['tail']}. "
        "Each cell: mean ± half-width of the 95 % Student-t interval over the seeds "
        "(episode at 95 %: over the runs that converged). "
        f"Training wall time, summed over the runs: {wall / 60:.1f} min.",
        "",
        "| scheme | chain | trust term in reward | converged | episode at 95 % | "
        "start reward | plateau reward | plateau TCR | plateau malicious share |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, s in summ["schemes"].items():
        cells = [
            name,
            chain[name],
            "yes" if trust_term[name] else "no",
            f"{s['converged']}/{s['runs']}",
            *(_cell(k, s[k]) for k in RUN_FIGURES),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        "Rewards with and without the trust term (+w_R·R_j per offload) are on different "
        "scales; the TCR curve compares the schemes on one.",
        "",
    ]
    return "\n".join(lines)


def csv_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The CSV's lines: one per (scheme, seed, episode), the job's columns and the training
    log's."""
    flat = []
    for r in rows:
        head = {k: r[k] for k in ("scheme", "scenario", "seed", "engine")}
        flat += [{**head, **e} for e in r.get("curve", [])]
    return flat


def plot(plan: Plan, summ: dict[str, Any], out: Path) -> Path:
    """One panel per `CURVES` column: each scheme's mean curve over the seeds, its 95 % band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(CURVES), figsize=(5.2 * len(CURVES), 3.8))
    for ax, (key, label) in zip(axes, CURVES.items(), strict=True):
        for name, s in summ["schemes"].items():
            band = s["curve"][key]
            mean = np.array([np.nan if m is None else m for m in band["mean"]])
            ci = np.array([0.0 if c is None else c for c in band["ci95"]])
            x = np.arange(1, len(mean) + 1)
            (line,) = ax.plot(x, mean, label=name)
            ax.fill_between(x, mean - ci, mean + ci, color=line.get_color(), alpha=0.2)
        ax.set_xlabel("training episode")
        ax.set_ylabel(label)
        ax.legend(fontsize=7)
    fig.suptitle(
        f"convergence, {plan.scenario}, seeds {plan.seeds[0]}-{plan.seeds[-1]} (mean, 95 % band)"
    )
    fig.tight_layout()
    p = out / f"{plan.experiment}.png"
    fig.savefig(p, dpi=120)
    plt.close(fig)
    return p
