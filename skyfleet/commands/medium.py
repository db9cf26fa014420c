"""`skyfleet medium --keys OUT/medium --start UNIX [--listen HOST:PORT]`: the radio between
nodes that run as programs of their own (`swarm.radio.MediumServer`): the A2A model's delay,
range and outage between the aircraft, where their beacons say they are. Nodes and the ground
gateway send it their frames (node j's on PORT + 1 + j); it binds each sender's address on its
first genuinely signed frame. It runs until the swarm's clock passes the slots and the drain,
then prints what it forwarded and dropped.
"""

from __future__ import annotations

import argparse
import json

from skyfleet.commands import (
    add_options,
    address,
    kit_from_args,
    run_length_from_args,
    scenario_from_args,
    stop_signals,
    swarm_clock_from_args,
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_options(p, "kit", "scenario", "set", "seed")
    p.add_argument(
        "--listen",
        metavar="HOST:PORT",
        default="127.0.0.1:14600",
        help="its own port (PORT + 1 + j: node j's) (default 127.0.0.1:14600)",
    )
    add_options(p, "start", "clock-speedup", "duration", "drain", "json")


def main(args: argparse.Namespace) -> int:
    from skyfleet.swarm.radio import MediumServer

    sc, seed = scenario_from_args(args)
    kit = kit_from_args(args)
    clock = swarm_clock_from_args(args)
    host, port = address("--listen", args.listen)
    _, slots, drain = run_length_from_args(args, sc)
    try:
        medium = MediumServer(sc, seed, kit.links, clock, host, port)
    except OSError as err:
        from skyfleet.errors import UsageError

        raise UsageError(f"--listen = {args.listen!r}: {err.strerror}") from None
    with stop_signals() as stop:
        try:
            medium.serve(slots * sc.sim.slot_s + drain, stop)
        finally:
            medium.close()
    out = medium.stats()
    print(json.dumps(out) if args.json else f"medium: {out}")
    return 0
