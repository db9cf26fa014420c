"""`skyfleet scenario list | show NAME [--set k=v]`."""

from __future__ import annotations

import argparse

from skyfleet.config import load_scenario, scenario_to_toml, shipped_scenarios


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("action", choices=["list", "show"])
    p.add_argument("name", nargs="?", default="baseline", help="shipped name or TOML path")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="K=V")


def main(args: argparse.Namespace) -> int:
    if args.action == "list":
        for name in shipped_scenarios():
            print(name)
        return 0
    print(scenario_to_toml(load_scenario(args.name, args.overrides)), end="")
    return 0
