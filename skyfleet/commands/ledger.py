"""`skyfleet ledger verify FILE`: re-check every hash, signature, QC and checkpoint.

Exit 0 when the whole chain checks; exit 1 with one line naming the first bad height and
what is wrong; a missing or unreadable file is a usage error (one line, exit 2).
"""

from __future__ import annotations

import argparse
import os

from skyfleet.cli import UsageError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("action", choices=["verify"])
    p.add_argument("file", help="ledger file (SQLite) written by `skyfleet run --ledger`")


def main(args: argparse.Namespace) -> int:
    from skyfleet.trust.ledger import Ledger, LedgerError

    path = args.file
    if not os.path.isfile(path):
        raise UsageError(f"no such ledger file: {path}")
    if not os.access(path, os.R_OK):
        raise UsageError(f"cannot read ledger file: {path}")
    try:
        ledger = Ledger.open(path)
    except LedgerError as err:
        print(f"{path}: {err}")
        return 1
    try:
        res = ledger.verify()
    finally:
        ledger.close()
    print(f"{path}: {res.line()}")
    return 0 if res.ok else 1
