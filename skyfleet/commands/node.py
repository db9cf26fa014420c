"""`skyfleet node --id I --keys OUT/node-II --vehicle URL --start UNIX [--mesh HOST:PORT]`:
one aircraft's whole agent as a program of its own (`swarm.node.Node`) — its vehicle link, its
decision, its offload protocol, its SS-PBFT replica and ledger, its radio — as it runs on a
companion computer. It connects to its autopilot and takes it over at its launch altitude,
waits for the swarm's clock to start, runs the slots, keeps beaconing and serving sync for
``--drain`` seconds, lands the vehicle (``--on-exit``) and prints its report.

A scheme that decides for the whole fleet at once (`gto`'s game, `flao`'s averaging) cannot
run in one aircraft and is refused. With the chain on, the node runs the real engine
(SS-PBFT over the mesh, its own ledger): the closed form is a model of a chain, not one a node
can run.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from skyfleet.commands import (
    add_options,
    address,
    count,
    gcs_sysid_from_args,
    kit_from_args,
    run_length_from_args,
    scenario_from_args,
    scheme_from_args,
    stop_signals,
    swarm_clock_from_args,
    vehicle_key_from_args,
)
from skyfleet.errors import UsageError

FLEET_SCHEMES = {
    "gto": "its game is played by every aircraft at once over a shared view",
    "flao": "its federated averaging needs every aircraft's model at one place",
}
"""Schemes that decide for the fleet at once, and why a node cannot run them alone."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    from skyfleet.brain.schemes import scheme_names

    p.add_argument("--id", metavar="I", required=True, help="this aircraft's node id (0..N-1)")
    add_options(p, "kit")
    p.add_argument(
        "--vehicle",
        metavar="URL",
        required=True,
        help="its autopilot: udpout:HOST:PORT or HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT, "
        "serial:DEVICE[:BAUD]",
    )
    add_options(p, "vehicle-key", "gcs-sysid", "mesh")
    p.add_argument(
        "--listen",
        metavar="HOST:PORT",
        default="127.0.0.1:0",
        help="its own radio address (default 127.0.0.1 and any free port)",
    )
    add_options(p, "start", "clock-speedup", "duration")
    add_options(p, "drain")
    p.add_argument("--scheme", default="greedy", help=f"one of: {', '.join(scheme_names())}")
    add_options(p, "policy", "scenario", "set", "seed", "no-chain")
    p.add_argument(
        "--ledger",
        metavar="FILE",
        help="its ledger (SQLite; a new file, never overwritten; default: node-II.db here)",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the --ledger file this node kept before it stopped (it must be this "
        "chain's; its blocks are checked again, what it missed comes from its peers); a "
        "new one if there is none",
    )
    p.add_argument(
        "--on-exit",
        choices=["land", "rtl", "hold"],
        default="land",
        help="what the vehicle is told at the end (default land: where it is)",
    )
    p.add_argument("--report", metavar="FILE", help="also write the report (JSON) here")
    add_options(p, "json")


def main(args: argparse.Namespace) -> int:
    from skyfleet.config import replace
    from skyfleet.flight.mavlink_fleet import FleetError
    from skyfleet.flight.transports import check_url
    from skyfleet.swarm.node import Node, NodeConfig
    from skyfleet.trust.ledger import LedgerError

    if args.scheme in FLEET_SCHEMES:
        raise UsageError(f"--scheme = {args.scheme!r}: not in a node: {FLEET_SCHEMES[args.scheme]}")
    scheme = scheme_from_args(args)
    sc, seed = scenario_from_args(args, scheme)
    node = count("--id", args.id, 0)
    assert node is not None
    if node >= sc.n_uav:
        raise UsageError(f"--id = {node}: the scenario has {sc.n_uav} aircraft (0..{sc.n_uav - 1})")
    if sc.trust.enabled and sc.trust.engine != "pbft":
        sc = replace(sc, **{"trust.engine": "pbft"})
    kit = kit_from_args(args, node if sc.trust.enabled else None)
    if set(kit.links) < set(range(sc.n_uav)):
        raise UsageError(f"--keys: the kit's link keys are for fewer than {sc.n_uav} aircraft")
    try:
        url = check_url(args.vehicle)
    except ValueError as err:
        raise UsageError(f"--vehicle: {err}") from None
    ledger = Path(args.ledger or f"node-{node:02d}.db")
    resume = bool(args.resume) and ledger.exists()
    if sc.trust.enabled and ledger.exists() and not resume:
        raise UsageError(
            f"--ledger = {str(ledger)!r}: exists (a ledger is never overwritten; --resume "
            "continues it)"
        )
    if not ledger.resolve().parent.is_dir():
        raise UsageError(f"--ledger = {str(ledger)!r}: its directory does not exist")
    duration, _, drain = run_length_from_args(args, sc)
    cfg = NodeConfig(
        scenario=sc,
        seed=seed,
        node=node,
        kit=kit,
        vehicle=url,
        mesh=address("--mesh", args.mesh),
        clock=swarm_clock_from_args(args),
        duration_s=duration,
        scheme=scheme,
        drain_s=drain,
        ledger_path=str(ledger) if sc.trust.enabled else None,
        resume=resume,
        vehicle_key=vehicle_key_from_args(args, f"node {node}'s vehicle"),
        gcs_sysid=gcs_sysid_from_args(args),
        bind=address("--listen", args.listen, any_port=True),
        on_exit=args.on_exit,
    )
    try:
        n = Node(cfg)
    except LedgerError as err:  # --resume: not this chain's ledger, or a block fails its check
        raise UsageError(f"--ledger: {err}") from None
    landed = True
    try:
        with stop_signals() as stop:
            stop.at_once = True  # nothing to wind down before the vehicle is ours
            print(f"skyfleet node {node}: taking its vehicle over at {url}", file=sys.stderr,
                  flush=True)  # fmt: skip
            try:
                n.take_off()
            except FleetError as err:
                print(f"skyfleet node: {err}", file=sys.stderr)
                return 1
            stop.at_once = False
            t = cfg.clock.now()
            when = (
                f"{-t:.1f} s before the start" if t < 0 else f"{t:.1f} s late: joins the next slot"
            )
            print(f"skyfleet node {node}: vehicle taken over, {when}", file=sys.stderr)
            n.run(stop)
            landed = n.leave()
    finally:
        n.close()
    out = n.report() | {"vehicle_landed": landed, "scheme": args.scheme, "seed": seed}
    text = json.dumps(out)
    if args.report:
        Path(args.report).write_text(text + "\n")
    if args.json:
        print(text)
    else:
        head = out.get("ledger_head", {})
        print(
            f"node {node}: {out['completed']}/{out['tasks']} tasks completed, ledger height "
            f"{head.get('height', '-')}, setpoints {out['setpoint_hz'] or 0:.1f} Hz, closest "
            f"neighbour {out['min_separation_m']} m"
        )
    return 0
