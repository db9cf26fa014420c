"""`skyfleet experiment NAME`: the paper's evaluation over seeds — compare, ablation,
convergence, sweep-agents, sweep-arrival, sweep-density — as CSV, a markdown table (mean ±
95 % CI, and skychain − each other scheme paired by seed), PNG plots and JSON.

Each job is one `run_episode` of one (scheme, scenario point, seed): what `skyfleet run` with
that seed measures; a `convergence` job is one training run of one (learned scheme, seed).
The results go to ``--out DIR``; a file already there is never overwritten unless ``--force``
is given (the check runs before any job, so no work is lost to it)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from skyfleet.commands import add_options, count, progress_bar
from skyfleet.errors import UsageError
from skyfleet.experiments.executor import EXECUTORS, check_executor, run_jobs
from skyfleet.experiments.jobs import (
    DEFAULT_CACHE,
    EXPERIMENTS,
    QUICK,
    QUICK_TRAIN_EPISODES,
    TRAIN_EPISODES,
    plan_experiment,
)

DEFAULT_SEEDS = 5
SHOWN = ("compare", "ablation", "convergence")
"""The experiments whose default schemes `--help` lists (the sweeps take compare's)."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "name",
        choices=list(EXPERIMENTS),
        help="; ".join(f"{k}: {v.help}" for k, v in EXPERIMENTS.items()),
    )
    p.add_argument(
        "--seeds", default=str(DEFAULT_SEEDS), metavar="K", help="seeds 1..K per point and scheme"
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help=f"{QUICK['sim.slots']} slots and the closed-form chain (bundled policies); "
        f"convergence: {QUICK_TRAIN_EPISODES} training episodes with shortened warm-ups "
        f"(instead of {TRAIN_EPISODES})",
    )
    p.add_argument(
        "--episodes",
        metavar="E",
        help=f"training episodes per run (default {TRAIN_EPISODES}; convergence --quick: "
        f"{QUICK_TRAIN_EPISODES}): of convergence's runs, and without --quick of the policies "
        "the other experiments train",
    )
    p.add_argument(
        "--cache",
        metavar="DIR",
        default=str(DEFAULT_CACHE),
        help="without --quick: where trained policies are kept, one file per (scheme, "
        "training scenario, seed, recipe hash) with its training log, and reused — by "
        "convergence too (default: %(default)s)",
    )
    p.add_argument(
        "--schemes",
        metavar="A,B,…",
        help="comma-separated schemes (default: "
        + "; ".join(f"{k}: {','.join(v.schemes)}" for k, v in EXPERIMENTS.items() if k in SHOWN)
        + "; the sweeps: as compare)",
    )
    add_options(
        p,
        "scenario",
        "set",
        scenario={"default": None, "help": "shipped name or TOML path (default: baseline)"},
    )
    p.add_argument(
        "--policy",
        dest="policies",
        action="append",
        default=[],
        metavar="SCHEME=PATH",
        help="weights of a learned scheme (default: its bundled policy; repeatable)",
    )
    p.add_argument("--executor", default="local", help=f"one of: {', '.join(EXECUTORS)}")
    p.add_argument(
        "--address",
        metavar="ADDR",
        help="with --executor ray: a running Ray cluster (host:port of its head, or 'auto'); "
        "default: a local Ray instance with --workers CPUs",
    )
    p.add_argument("--workers", metavar="N", help="worker processes (default: one per core)")
    p.add_argument("--out", metavar="DIR", help="output directory (default: results/NAME-SCENARIO)")
    p.add_argument("--force", action="store_true", help="overwrite result files in --out")
    add_options(p, "json", "progress")


def _policies(items: list[str]) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            raise UsageError(f"--policy = {item!r}: expected SCHEME=PATH")
        out[name] = path
    return out


def cache_dir(path: str) -> Path:
    """The policy cache, created and checked writable before any job runs (so no training is
    lost to it)."""
    d = Path(path)
    try:
        d.mkdir(parents=True, exist_ok=True)
        probe = d / ".write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as err:
        raise UsageError(f"--cache = {path!r}: cannot write there ({err.strerror})") from None
    return d


def _write_whole(target: Path, data: bytes) -> None:
    """Write a file whole or not at all (a temporary file renamed)."""
    tmp = target.with_suffix(".tmp")
    tmp.write_bytes(data)
    tmp.replace(target)


def keep_policy(path: str | None, row: dict) -> None:
    """Write a training run's policy into the cache (`row`'s `actor_npz`, popped), and its
    row, the training log included, beside it (`log_file`): the log first, so a policy in the
    cache has its log (what convergence reads instead of training again)."""
    from skyfleet.experiments.jobs import log_file

    assert path is not None
    data = row.pop("actor_npz")
    _write_whole(log_file(path), json.dumps(row).encode("utf-8"))
    _write_whole(Path(path), data)


def command_line(args: argparse.Namespace, seeds: int) -> str:
    """The command that regenerates these results (written beside them)."""
    parts = ["skyfleet experiment", args.name, "--scenario", args.scenario or "baseline"]
    parts += ["--seeds", str(seeds)]
    if args.quick:
        parts.append("--quick")
    if args.episodes:
        parts += ["--episodes", str(args.episodes)]
    if args.schemes:
        parts += ["--schemes", args.schemes]
    parts += [f"--set '{s}'" for s in args.overrides]
    parts += [f"--policy {p}" for p in args.policies]
    return " ".join(parts)


def output_dir(args: argparse.Namespace, names: list[str], scenario: str) -> Path:
    """The checked output directory (created): not a file, and none of `names` in it unless
    --force."""
    out = Path(args.out) if args.out else Path("results") / f"{args.name}-{scenario}"
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out = {str(out)!r}: exists and is not a directory")
    if not args.force:
        there = [n for n in names if (out / n).exists()]
        if there:
            raise UsageError(
                f"--out = {str(out)!r}: {there[0]} exists (give --force to overwrite, or "
                "another --out)"
            )
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise UsageError(f"--out = {str(out)!r}: cannot create it ({err.strerror})") from None
    return out


def main(args: argparse.Namespace) -> int:
    from skyfleet.experiments import outputs
    from skyfleet.experiments.jobs import metric_keys

    seeds = count("--seeds", args.seeds, 1)
    episodes = count("--episodes", args.episodes, 1)
    workers = count("--workers", args.workers, 1)
    check_executor(args.executor, args.address)
    schemes = None
    if args.schemes is not None:
        schemes = [s.strip() for s in args.schemes.split(",") if s.strip()]
    plan = plan_experiment(
        args.name,
        args.scenario or "baseline",
        schemes,
        seeds or DEFAULT_SEEDS,
        args.quick,
        args.overrides,
        _policies(args.policies),
        episodes,
        args.cache,
    )
    out = output_dir(args, outputs.file_names(plan), plan.scenario)
    todo = [j for j in plan.jobs if j.index not in plan.cached_rows]
    total = len(plan.trainings) + len(todo)
    bar = progress_bar(total, "jobs", enabled=args.progress or sys.stderr.isatty())
    done = [0]

    def say(line: str) -> None:
        if bar.disable:
            print(line, file=sys.stderr, flush=True)
        else:
            bar.set_postfix_str(line, refresh=False)
            bar.update(1)

    def on_trained(job, row) -> None:
        done[0] += 1
        keep_policy(job.train_to, row)
        say(
            f"[{done[0]}/{total}] trained {job.scheme} seed {job.seed} ({job.episodes} "
            f"episodes, last tcr {row['tcr']:.3f}): {job.train_to}"
        )

    def on_done(job, row) -> None:
        done[0] += 1
        if "actor_npz" in row:  # a convergence run without --quick: its policy, to the cache
            keep_policy(job.train_to, row)
        at = "" if job.value is None else f" {plan.axis}={job.value}"
        what = (
            f"tcr {row['tcr']:.3f} delay {row['delay_s']:.2f} s"
            if row["status"] == "ok"
            else row["status"]
        )
        say(f"[{done[0]}/{total}] {job.scheme}{at} seed {job.seed}: {what}")

    to_cache = len(plan.trainings) + sum(j.train_to is not None for j in todo)
    if to_cache or plan.cached:
        print(
            f"policies: {to_cache} to train, {plan.cached} from {args.cache}",
            file=sys.stderr,
            flush=True,
        )
    if to_cache:
        cache_dir(args.cache)
    if plan.trainings:
        run_jobs(plan.trainings, args.executor, workers, on_trained, args.address)
    ran = iter(run_jobs(todo, args.executor, workers, on_done, args.address) if todo else [])
    rows = [
        plan.cached_rows[j.index] if j.index in plan.cached_rows else next(ran) for j in plan.jobs
    ]
    bar.close()
    summ = outputs.write_all(
        plan, rows, metric_keys(rows), out, command_line(args, seeds or DEFAULT_SEEDS)
    )
    if args.json:
        print(json.dumps(summ))
    else:
        print((out / f"{plan.experiment}.md").read_text("utf-8"), end="")
        print(f"wrote {', '.join(str(out / n) for n in outputs.file_names(plan))}")
    return 0
