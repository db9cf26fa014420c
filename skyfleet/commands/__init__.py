"""Subcommands of `skyfleet` (see `skyfleet.cli.COMMANDS`), and the arguments they share."""

from __future__ import annotations

import argparse


def add_overrides_argument(p: argparse.ArgumentParser) -> None:
    """``--set section.key=value``, repeatable, into ``args.overrides``."""
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="K=V",
        help="override a scenario value, e.g. tasks.arrival_rate=0.9 (repeatable)",
    )


def add_scenario_arguments(p: argparse.ArgumentParser) -> None:
    """``--scenario NAME|PATH`` and ``--set K=V``: every command that takes a scenario."""
    p.add_argument("--scenario", default="baseline", help="shipped name or path to a TOML file")
    add_overrides_argument(p)
