"""`skyfleet …` — a thin front end over the library.

Each subcommand lives in `skyfleet.commands.<module>` and exposes `add_arguments(parser)` and
`main(args) -> int`; this table maps names to modules, so adding a command is one line. A user's
mistake (a bad scenario, an unknown scheme, a missing file) is a `UsageError` or `ScenarioError`:
it prints one line on stderr and exits 2, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from skyfleet.errors import USER_ERRORS, UsageError

COMMANDS: dict[str, tuple[str, str]] = {
    "run": ("skyfleet.commands.run", "run one episode of a scheme in the fast path"),
    "scenario": ("skyfleet.commands.scenario", "list shipped scenarios or show one resolved"),
    "experiment": (
        "skyfleet.commands.experiment",
        "run the paper's evaluation over seeds: compare schemes, sweep N, λ or C",
    ),
    "train": ("skyfleet.commands.train", "train the hybrid-action MADDPG on a scenario"),
    "eval": ("skyfleet.commands.eval", "evaluate a trained policy over episodes"),
    "export": ("skyfleet.commands.export", "export a trained actor as plain numpy arrays"),
    "ledger": ("skyfleet.commands.ledger", "verify a ledger file"),
    "sitl": ("skyfleet.commands.sitl", "start N simulated MAVLink vehicles (JSBSim)"),
    "swarm": ("skyfleet.commands.swarm", "run the SIL swarm: N agents flying N sitl vehicles"),
    "fly": ("skyfleet.commands.fly", "fly one agent on one MAVLink autopilot (numpy actor)"),
    "node": ("skyfleet.commands.node", "run one aircraft's whole agent: its vehicle, chain, radio"),
    "medium": ("skyfleet.commands.medium", "run the radio between nodes (the A2A medium emulator)"),
    "ground": ("skyfleet.commands.ground", "run the ground gateway: devices upload tasks to nodes"),
    "keys": ("skyfleet.commands.keys", "issue the kits (keys, genesis) of a swarm of nodes"),
}


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, no usage dump
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser; only `command`'s module is imported (so `skyfleet run` never loads torch
    for a command that does not need it)."""
    parser = _Parser(prog="skyfleet", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name, (module, help_) in COMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        if name == command:
            mod = importlib.import_module(module)
            mod.add_arguments(p)
            p.set_defaults(_module=mod)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(command if command in COMMANDS else None)
    args = parser.parse_args(argv)
    try:
        return int(args._module.main(args) or 0)
    except USER_ERRORS as err:
        print(f"skyfleet {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"skyfleet {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0


__all__ = ["COMMANDS", "UsageError", "build_parser", "main"]
