"""`skyfleet scenario list | show NAME [--set k=v]`."""

from __future__ import annotations

import argparse

from skyfleet.commands import add_options
from skyfleet.config import (
    load_scenario,
    load_sweep,
    scenario_to_toml,
    shipped_scenarios,
    sweep_names,
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "action",
        choices=["list", "show", "sweep"],
        help="list: shipped scenarios and sweeps; show NAME: resolved TOML; "
        "sweep NAME: the points of a sweep axis (to run them: skyfleet experiment sweep-agents, "
        "sweep-arrival or sweep-density)",
    )
    p.add_argument("name", nargs="?", default="baseline", help="shipped name or TOML path")
    add_options(p, "set")


def main(args: argparse.Namespace) -> int:
    if args.action == "list":
        for name in shipped_scenarios():
            print(name)
        for name in sweep_names():
            print(f"sweep {name}")
        return 0
    if args.action == "sweep":
        label, points = load_sweep(args.name)
        for value, sc in points:
            print(
                f"{label} = {value}: n_uav={sc.n_uav} lambda={sc.tasks.arrival_rate} "
                f"C=[{sc.tasks.density_min_cycles_per_bit:g}, "
                f"{sc.tasks.density_max_cycles_per_bit:g}]"
            )
        return 0
    print(scenario_to_toml(load_scenario(args.name, args.overrides)), end="")
    return 0
