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
    number,
    scenario_from_args,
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
    add_options(p, "start", "clock-speedup", "duration")
    p.add_argument("--drain", metavar="S", default="15", help="sim s after the slots (default 15)")
    add_options(p, "json")


def main(args: argparse.Namespace) -> int:
    from skyfleet.commands.node import stop_signals
    from skyfleet.swarm.radio import MediumServer

    sc, seed = scenario_from_args(args)
    kit = kit_from_args(args)
    clock = swarm_clock_from_args(args)
    host, port = address("--listen", args.listen)
    duration = number("--duration", args.duration)
    drain = number("--drain", args.drain)
    assert duration is not None and drain is not None
    slots = max(1, round(duration / sc.sim.slot_s))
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
