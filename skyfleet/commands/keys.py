"""`skyfleet keys issue --out DIR [--vehicles N] [--store DIR]`: the CA issues every program of
a swarm of nodes its kit (`swarm.kit`): OUT/node-NN (its identity key, the genesis, the
link-key table), OUT/ground and OUT/medium (the link-key table). Fresh keys from the OS
CSPRNG unless ``--store`` names a consortium key store (reused, or created). Nothing already
there is overwritten.
"""

from __future__ import annotations

import argparse

from skyfleet.commands import add_options, count, scenario_from_args
from skyfleet.errors import UsageError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("action", choices=["issue"])
    p.add_argument("--out", metavar="DIR", required=True, help="where the kits go")
    p.add_argument(
        "--vehicles", metavar="N", help="aircraft (default: the scenario's n_uav; --set n_uav=N)"
    )
    p.add_argument(
        "--store",
        metavar="DIR",
        help="the consortium's key store (reused, or created with fresh keys; default: fresh "
        "keys, kept only in the kits)",
    )
    add_options(p, "scenario", "set", "seed")


def main(args: argparse.Namespace) -> int:
    from pathlib import Path

    from skyfleet.swarm.kit import issue, node_dir

    n = count("--vehicles", args.vehicles, 1)
    if n is not None:
        args.overrides = [*args.overrides, f"n_uav={n}"]
    sc, seed = scenario_from_args(args)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out = {args.out!r}: not a directory")
    if not out.resolve().parent.is_dir():
        raise UsageError(f"--out = {args.out!r}: its parent directory does not exist")
    store = args.store
    if store and Path(store).is_dir() and any(Path(store).iterdir()):
        if not (Path(store) / "ca.key").is_file():
            raise UsageError(f"--store = {store!r}: not a skyfleet key store (no ca.key)")
    try:
        genesis = issue(sc, sc.n_uav, seed, store, out)
    except FileExistsError as err:
        raise UsageError(f"--out: {err}") from None
    except ValueError as err:
        raise UsageError(f"--store: {err}") from None
    print(
        f"kits for {sc.n_uav} nodes, the ground and the medium in {out} "
        f"({node_dir(0)} … {node_dir(sc.n_uav - 1)}, ground, medium); "
        f"chain {genesis.chain_id.hex()[:16]}…"
    )
    return 0
