"""Merkle root over transaction hashes (SHA-256, RFC 6962-style domain separation)."""

from __future__ import annotations

from skyfleet.trust.identity import sha256

EMPTY_ROOT = sha256(b"")


def merkle_root(leaves: list[bytes]) -> bytes:
    """Root of the leaf byte strings; an odd node is promoted unchanged (no duplication, so
    two different lists never share a root)."""
    if not leaves:
        return EMPTY_ROOT
    level = [sha256(b"\x00" + leaf) for leaf in leaves]
    while len(level) > 1:
        nxt = [sha256(b"\x01" + level[i] + level[i + 1]) for i in range(0, len(level) - 1, 2)]
        if len(level) % 2:
            nxt.append(level[-1])
        level = nxt
    return level[0]
