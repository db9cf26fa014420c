"""`skyfleet ground --keys OUT/ground --start UNIX [--mesh HOST:PORT]`: the ground gateway as a
program of its own (`swarm.gateway.GroundGateway`): the scenario's ground devices release
their tasks each slot and upload each to its home aircraft over the medium, signed with the
gateway's link key. It stops when the last slot's uploads are sent.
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
    add_options(p, "kit", "scenario", "set", "seed", "mesh", "start", "clock-speedup")
    add_options(p, "duration", "drain", "json")


def main(args: argparse.Namespace) -> int:
    from skyfleet.swarm.gateway import GroundGateway

    sc, seed = scenario_from_args(args)
    kit = kit_from_args(args)
    clock = swarm_clock_from_args(args)
    mesh = address("--mesh", args.mesh)
    _, slots, drain = run_length_from_args(args, sc)
    gw = GroundGateway(sc, seed, kit.links, clock, mesh)
    with stop_signals() as stop:
        try:
            # uploads that would complete later than a second before the nodes stop are not
            # sent, only counted
            gw.run(slots, slots * sc.sim.slot_s + max(drain - 1.0, 0.0), stop)
        finally:
            gw.close()
    out = gw.stats()
    print(json.dumps(out) if args.json else f"ground: {out}")
    return 0
