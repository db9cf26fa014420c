"""`skyfleet ledger verify FILE [--ca HEX]`: re-check every hash, signature, QC, order
certificate and checkpoint.

Exit 0 when the whole chain checks (the line says how far a quorum-signed checkpoint reaches
and prints the CA key); exit 1 with one line naming the first bad height and what is wrong;
a missing or unreadable file is a usage error (one line, exit 2). A ledger is only as
trustworthy as its CA: `--ca` pins the consortium's CA public key (hex), so a file re-signed
from genesis under another CA is refused. Every prefix of a ledger verifies, so `--head
HEIGHT:HASH` (as `run --json` and `swarm --json` report each ledger's head) pins where it
ended: a file cut back to a shorter chain, or a different block at that height, fails.
"""

from __future__ import annotations

import argparse
import os

from skyfleet.cli import UsageError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("action", choices=["verify"])
    p.add_argument("file", help="ledger file (SQLite) written by `skyfleet run --ledger`")
    p.add_argument("--ca", metavar="HEX", help="expected CA public key (64 hex digits)")
    p.add_argument(
        "--head",
        metavar="HEIGHT:HASH",
        help="the head the run reported (ledger_head): fail on a shorter or different chain",
    )


def main(args: argparse.Namespace) -> int:
    from skyfleet.trust.ledger import Head, Ledger, LedgerError

    path = args.file
    if not os.path.isfile(path):
        raise UsageError(f"no such ledger file: {path}")
    if not os.access(path, os.R_OK):
        raise UsageError(f"cannot read ledger file: {path}")
    pinned = None
    if args.ca is not None:
        try:
            pinned = bytes.fromhex(args.ca)
        except ValueError:
            pinned = b""
        if len(pinned) != 32:
            raise UsageError(f"--ca = {args.ca!r}: expected 64 hex digits (an Ed25519 public key)")
    head = None
    if args.head is not None:
        try:
            head = Head.parse(args.head)
        except ValueError as err:
            raise UsageError(f"--head = {args.head!r}: {err}") from None
    try:
        ledger = Ledger.open(path)
    except LedgerError as err:
        print(f"{path}: {err}")
        return 1
    try:
        if pinned is not None and ledger.ca_public != pinned:
            print(f"{path}: ledger: CA key {ledger.ca_public.hex()} is not the pinned --ca")
            return 1
        res = ledger.verify()
        short = ledger.check_head(head) if head is not None and res.ok else ""
    finally:
        ledger.close()
    if short:
        print(f"{path}: ledger: {short}")
        return 1
    pin = f", head {head.text()} as pinned" if head is not None else ""
    ca = f" (CA {ledger.ca_public.hex()}{pin})" if res.ok else ""
    print(f"{path}: {res.line()}{ca}")
    return 0 if res.ok else 1
