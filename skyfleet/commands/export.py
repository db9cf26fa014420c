"""`skyfleet export`: write a trained actor as plain numpy arrays (`.npz`), loadable with
`skyfleet.brain.export.load_actor` on a machine without torch."""

from __future__ import annotations

import argparse
from pathlib import Path

from skyfleet.errors import UsageError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--policy",
        required=True,
        help="bundled, an actor .npz, a checkpoint .pt or a training directory",
    )
    p.add_argument("--out", required=True, help="output file, e.g. actor.npz")


def main(args: argparse.Namespace) -> int:
    from skyfleet.brain.export import save_actor
    from skyfleet.brain.policy import load_policy

    out = Path(args.out)
    if out.suffix != ".npz":
        raise UsageError(f"--out = {args.out!r}: expected a file name ending in .npz")
    if not out.resolve().parent.is_dir():
        raise UsageError(f"--out = {args.out!r}: its directory does not exist")
    actor = load_policy(args.policy)
    save_actor(out, actor.arrays, actor.meta)
    n_params = sum(int(a.size) for a in actor.arrays.values())
    print(
        f"wrote {out}: obs_dim {actor.obs_dim}, {actor.n_targets} targets, "
        f"{'shared' if actor.shared else 'per-agent'} actor for "
        f"{actor.n_agents if actor.fleet_size else 'any number of'} aircraft, "
        f"{n_params} parameters"
    )
    return 0
