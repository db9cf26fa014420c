"""`skyfleet run`: one episode of a scheme in the fast path, summary or JSON."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from skyfleet.brain.schemes import scheme_names, scheme_stats
from skyfleet.commands import (
    OPTIONS,
    add_options,
    keys_from_args,
    progress_bar,
    record_spec_from_args,
    scenario_from_args,
    scheme_from_args,
)
from skyfleet.errors import UsageError
from skyfleet.lacnet.episode import run_episode


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_options(p, "scenario", "set")
    p.add_argument("--scheme", default="greedy", help=f"one of: {', '.join(scheme_names())}")
    add_options(p, "slots", "seed", "policy", "chain", "no-chain", "record", "serve", "viewer")
    p.add_argument(
        "--ledger",
        metavar="FILE",
        help="write the chain's ledger to a SQLite file (implies --chain)",
    )
    add_options(
        p,
        "keys",
        "json",
        "progress",
        keys={"help": OPTIONS["keys"][1]["help"].removesuffix(")") + "; implies --chain)"},
    )


def main(args: argparse.Namespace) -> int:
    from skyfleet.lacnet.env import LacnetEnv

    scheme = scheme_from_args(args)
    record = record_spec_from_args(args)
    # a scheme runs with the chain only if it uses it (`Scheme.uses_chain`), as in the
    # experiments; asking for the chain's ledger or keys asks for the chain
    args.chain = args.chain or (bool(args.ledger or args.keys) and not args.no_chain)
    sc, seed = scenario_from_args(args, scheme, every_scheme=True)
    if args.ledger:
        if not sc.trust.enabled or sc.trust.engine != "pbft":
            raise UsageError('--ledger needs the chain on with trust.engine = "pbft"')
        if Path(args.ledger).exists():
            raise UsageError(
                f"--ledger = {args.ledger!r}: file exists (a ledger is never overwritten)"
            )
        if not Path(args.ledger).resolve().parent.is_dir():
            raise UsageError(f"--ledger = {args.ledger!r}: its directory does not exist")
    if args.keys and (not sc.trust.enabled or sc.trust.engine != "pbft"):
        raise UsageError('--keys needs the chain on with trust.engine = "pbft"')
    keys = keys_from_args(args, sc) if sc.trust.enabled and sc.trust.engine == "pbft" else None
    try:
        env = LacnetEnv(sc, seed=seed, ledger_path=args.ledger, keys=keys)
    except ValueError as err:
        if not args.keys or "key store" not in str(err):
            raise
        raise UsageError(f"--keys = {args.keys!r}: {err}") from None
    recorder = None
    if record:
        from skyfleet.record import open_recorder

        recorder = open_recorder(record)
    show = args.progress or (sys.stderr.isatty() and sc.sim.slots >= 200)
    bar = progress_bar(sc.sim.slots, "slots", enabled=show)

    def after_slot(env) -> None:
        if recorder:
            recorder.log_slot(env)
        bar.update(1)

    out = run_episode(
        env, scheme, seed, on_slot=after_slot, on_start=recorder.start if recorder else None
    )
    bar.close()
    wall = out["wall_s"]
    if recorder:
        recorder.close()
    stats = scheme_stats(scheme)
    if stats is not None:
        out["scheme_stats"] = stats
    out.update(
        {
            "scenario": sc.name,
            "scheme": args.scheme,
            "seed": seed,
            "wall_s": wall,
            "record": args.record,
            "ledger": args.ledger,
        }
    )
    if args.json:
        print(json.dumps(out, sort_keys=False), flush=True)
    else:
        print(format_summary(out), flush=True)
    if recorder:
        recorder.linger()
    return 0


def format_summary(out: dict) -> str:
    trust = "n/a (nothing offloaded)" if out["trust"] is None else f"{out['trust']:.3f}"
    n_mal = sum(1 for x in out["nodes"] if x["malicious"])
    lines = [
        f"scenario {out['scenario']}  scheme {out['scheme']}  seed {out['seed']}  "
        f"chain {'on' if out['chain'] else 'off'}",
        f"  slots            {out['slots']} x {out['slot_s']:g} s  ({out['wall_s']:.2f} s wall)",
        f"  tasks            {out['tasks']}  (offloaded {out['offload_share']:.1%})",
        f"  completion rate  {out['tcr']:.1%}",
        f"  mean delay       {out['delay_s']:.3f} s",
        f"  energy per task  {out['energy_task_j']:.3f} J",
        f"  system energy    {out['energy_system_j']:.1f} J/slot "
        f"({out['energy_system_per_uav_j']:.1f} J/slot per aircraft)",
        f"  trust            {trust}",
        f"  to malicious     {out['malicious_share']:.1%} of offloads ({n_mal} malicious aircraft)",
    ]
    if out.get("engine") == "pbft":
        lines.append(
            f"  chain            {out['blocks']} blocks, {out['txs']} txs, "
            f"{out['consensus_msgs']} consensus messages, {out['view_changes']} view changes, "
            f"{out['rejected']} rejected (Sybil)"
        )
    if out.get("scheme_stats", {}).get("games"):
        st = out["scheme_stats"]
        lines.append(
            f"  slot games       {st['games']}, {st['cap_hits']} hit the {st['max_rounds']}-round "
            f"cap without an equilibrium ({st['rounds_mean']:.1f} rounds on average)"
        )
    if out.get("record"):
        lines.append(f"  recording        {out['record']}")
    if out.get("ledger"):
        lines.append(f"  ledger           {out['ledger']}")
    return "\n".join(lines)
