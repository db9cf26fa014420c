"""`skyfleet swarm`: the SIL swarm — N sitl vehicles flown over MAVLink by N agents that talk
offloading to each other over the signed skyfleet dialect through the A2A medium.

Prints the same summary and JSON keys as `skyfleet run`, plus `dropped_frames` (per reason),
`min_separation_m`, `setpoint_hz_min`, `ledger_heads` (node id → its ledger's head, height and
block hash, hex, for `ledger verify --head HEIGHT:HASH`; with the
real chain engine every node keeps its own ledger, in `--ledger DIR` if given) and `wall_s`.
Progress goes to stderr. See docs/swarm.md.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path

from skyfleet.brain.schemes import scheme_names
from skyfleet.commands import (
    add_options,
    count,
    gcs_sysid_from_args,
    keys_from_args,
    number,
    progress_bar,
    record_spec_from_args,
    scenario_from_args,
    scheme_from_args,
    vehicle_key_from_args,
)
from skyfleet.errors import UsageError


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_options(p, "scenario", "set")
    p.add_argument(
        "--vehicles",
        metavar="N",
        help="aircraft (default: the scenario's n_uav; stands for --set n_uav=N)",
    )
    p.add_argument("--scheme", default="greedy", help=f"one of: {', '.join(scheme_names())}")
    add_options(p, "policy", "seed")
    p.add_argument("--duration", metavar="S", default="60", help="simulated seconds (default 60)")
    p.add_argument(
        "--speedup",
        metavar="K",
        help="sim time at most K x wall time (1: real time; default: as fast as the CPUs allow)",
    )
    p.add_argument(
        "--autopilot",
        choices=["ardupilot", "px4"],
        default="ardupilot",
        help="the vehicles' mode encoding: ArduCopter GUIDED (default) or PX4 OFFBOARD",
    )
    p.add_argument(
        "--connect",
        metavar="URL,...",
        help="fly these running vehicles (one URL per aircraft, in node order: udpout:HOST:PORT, "
        "udpin:HOST:PORT, tcp:HOST:PORT, serial:DEVICE[:BAUD]) instead of starting sitl ones; "
        "their clock is wall time x --speedup (default 1)",
    )
    add_options(p, "record", "serve", "viewer")
    p.add_argument(
        "--nodes",
        choices=["lockstep", "processes"],
        default="lockstep",
        help="lockstep (default): every agent driven on one sim clock, bit-reproducible; "
        "processes: every aircraft a `skyfleet node` program of its own, with the medium and "
        "the ground as programs too, on the vehicles' wall clock x --speedup (default 1)",
    )
    p.add_argument(
        "--ledger",
        metavar="DIR",
        help="keep each node's ledger as DIR/node-NN.db (real chain engine; default: temporary)",
    )
    p.add_argument(
        "--on-exit",
        choices=["land", "rtl"],
        default="land",
        help="with --connect: what every vehicle flown is told at the end (default land: where "
        "it is); the swarm waits until each is landed and disarmed",
    )
    add_options(p, "vehicle-key", "gcs-sysid", "keys", "json", "progress")


def _stop_on_sigterm() -> None:
    """SIGTERM stops the swarm as Ctrl-C does: the loop unwinds and every vehicle is stopped."""

    def handler(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, handler)


def _urls(text: str) -> tuple[str, ...]:
    """One vehicle URL per aircraft, comma-separated (`flight.transports`: udpout:HOST:PORT or
    HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT, serial:DEVICE[:BAUD])."""
    from skyfleet.flight.transports import check_url

    out = []
    for part in text.split(","):
        try:
            out.append(check_url(part.strip()))
        except ValueError as err:
            raise UsageError(f"--connect: {err}") from None
    return tuple(out)


def _check_ledger_dir(where: str, sc) -> None:
    if not sc.trust.enabled or sc.trust.engine != "pbft":
        raise UsageError('--ledger needs the chain on with trust.engine = "pbft"')
    d = Path(where)
    if d.exists() and not d.is_dir():
        raise UsageError(f"--ledger = {where!r}: not a directory")
    if not d.resolve().parent.is_dir():
        raise UsageError(f"--ledger = {where!r}: its parent directory does not exist")
    old = sorted(p.name for p in d.glob("node-*.db")) if d.is_dir() else []
    if old:
        raise UsageError(
            f"--ledger = {where!r}: holds {old[0]} already (a ledger is never overwritten)"
        )


def _composed(args: argparse.Namespace, scheme) -> int:
    """`--nodes processes`: the swarm as programs (`swarm.composed.NodeSwarm`)."""
    from skyfleet.commands.node import FLEET_SCHEMES
    from skyfleet.config import replace, scenario_to_toml
    from skyfleet.swarm.composed import NodeSwarm

    if args.scheme in FLEET_SCHEMES:
        raise UsageError(f"--scheme = {args.scheme!r}: not with --nodes processes: "
                         f"{FLEET_SCHEMES[args.scheme]}")  # fmt: skip
    lockstep_only = {
        "--connect": args.connect,
        "--record": args.record,
        "--serve": args.serve,
        "--viewer": args.viewer,
        "--vehicle-key": args.vehicle_key,
    }
    for flag, given in lockstep_only.items():
        if given:
            raise UsageError(f"{flag}: not with --nodes processes")
    n = count("--vehicles", args.vehicles, 1)
    if n is not None:
        args.overrides = [*args.overrides, f"n_uav={n}"]
    duration = number("--duration", args.duration)
    speedup = number("--speedup", args.speedup) or 1.0
    sc, seed = scenario_from_args(args, scheme)
    if sc.trust.enabled and sc.trust.engine != "pbft":
        sc = replace(sc, **{"trust.engine": "pbft"})  # a node runs the real chain
    if args.ledger:
        _check_ledger_dir(args.ledger, sc)
    keys = keys_from_args(args, sc)
    assert duration is not None
    swarm = NodeSwarm(
        sc, scenario_to_toml(sc), seed, duration, args.scheme, args.policy, speedup, keys,
        args.ledger,
    )  # fmt: skip
    out = swarm.run()
    out.update(
        {"scenario": sc.name, "scheme": args.scheme, "seed": seed, "nodes_mode": "processes"}
    )
    _print(args, out)
    return 0


def main(args: argparse.Namespace) -> int:
    from skyfleet.swarm.driver import Swarm, SwarmSpec

    scheme = scheme_from_args(args)
    if args.nodes == "processes":
        return _composed(args, scheme)
    n = count("--vehicles", args.vehicles, 1)
    urls = _urls(args.connect) if args.connect else ()
    if urls and n is not None and n != len(urls):
        raise UsageError(f"--connect: {len(urls)} vehicles given, --vehicles = {n}")
    n = n or (len(urls) or None)
    if args.vehicle_key and not urls:
        raise UsageError("--vehicle-key needs --connect (the swarm's own vehicles get fresh keys)")
    vehicle_key = vehicle_key_from_args(args, "the --connect vehicles") if urls else None
    if n is not None:
        args.overrides = [*args.overrides, f"n_uav={n}"]
    duration = number("--duration", args.duration)
    speedup = number("--speedup", args.speedup)
    record = record_spec_from_args(args)
    sc, seed = scenario_from_args(args, scheme)
    if sc.n_uav > 64:
        raise UsageError(f"n_uav = {sc.n_uav}: the swarm runs at most 64 vehicles on one machine")
    if args.ledger:
        _check_ledger_dir(args.ledger, sc)
    keys = keys_from_args(args, sc)
    assert duration is not None
    slots = max(1, round(duration / sc.sim.slot_s))
    show = args.progress or (sys.stderr.isatty() and not args.json)
    bar = progress_bar(int(slots * sc.sim.slot_s), "sim s", enabled=show)

    def progress(now_s: float) -> None:
        bar.update(int(now_s) - bar.n)

    spec = SwarmSpec(
        sc,
        seed,
        duration,
        scheme,
        speedup=speedup,
        record=record if record else None,
        ledger_dir=args.ledger,
        keys=keys,
        autopilot=args.autopilot,
        connect=urls,
        vehicle_key=vehicle_key,
        gcs_sysid=gcs_sysid_from_args(args),
        on_exit=args.on_exit,
        on_progress=progress,
    )
    _stop_on_sigterm()
    swarm = Swarm(spec)
    out = swarm.run()
    bar.close()
    out.update({"scenario": sc.name, "scheme": args.scheme, "seed": seed, "record": args.record})
    _print(args, out)
    if swarm.recording is not None:
        swarm.recording.recorder.linger()
    return 0


def _print(args: argparse.Namespace, out: dict) -> None:
    if args.json:
        print(json.dumps(out))
    else:
        from skyfleet.commands.run import format_summary

        print(format_summary(out))
        d = out["dropped_frames"]
        print(f"  separation       min {out['min_separation_m']:.1f} m")
        print(f"  setpoints        min {out['setpoint_hz_min']:.1f} Hz per vehicle")
        print(f"  dropped frames   {', '.join(f'{k} {v}' for k, v in d.items() if v) or 'none'}")
        if out["ledger_heads"]:
            heads = {h["hash"] for h in out["ledger_heads"].values()}
            agree = "all honest agree" if out["ledgers_agree"] else "honest ledgers DIFFER"
            n, h = len(out["ledger_heads"]), out["ledger_height"]
            print(f"  node ledgers     {n} at height {h}, {len(heads)} distinct heads, {agree}")
    sys.stdout.flush()
