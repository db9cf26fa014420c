"""What each program of a swarm of nodes is given: its kit, a directory the CA issues.

A swarm run as separate programs (`skyfleet node`, `skyfleet medium`, `skyfleet ground`) has no
driver to hand out keys, so the consortium's CA writes one directory per program once
(`skyfleet keys issue`), and each program reads only its own:

* ``node-NN/`` — node NN's own Ed25519 private key (``identity.key``, raw 32 bytes), the genesis
  (``genesis.bin``: the members' public keys, the CA's record, the trust parameters), and the
  epoch's link-key table (``links.json``);
* ``ground/`` and ``medium/`` — the link-key table only (the ground gateway signs its task
  uploads with its own link key; the medium checks a frame's signature before it binds the
  address it came from to the node that signed it).

The link-key table is what `swarm.links.link_table` derives from the CA's link master: one
symmetric MAVLink 2 signing key per node and for the ground gateway. Every file is written with
mode 0600: the table is as secret as the identities.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

from skyfleet.swarm.links import link_table
from skyfleet.trust.genesis import Genesis, make_genesis
from skyfleet.trust.identity import Identity
from skyfleet.trust.keys import genesis_nonce, make_consortium

IDENTITY, GENESIS, LINKS = "identity.key", "genesis.bin", "links.json"


@dataclass(frozen=True)
class Kit:
    """One program's kit: the link-key table, and for a node its identity and the genesis."""

    links: dict[int, bytes]
    identity: Identity | None = None
    genesis: Genesis | None = None


def node_dir(node: int) -> str:
    return f"node-{node:02d}"


def _write(path: Path, data: bytes) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def issue(sc, n: int, seed: int, keys: str | None, out: str | Path) -> Genesis:
    """Write the kits of `n` nodes, the ground and the medium under `out` (which must not hold
    any kit yet); the consortium's keys come from `keys` as `trust.keys.make_consortium`
    takes them. Returns the genesis every node starts from."""
    cons = make_consortium(n, seed, keys)
    genesis = make_genesis(cons, sc.trust, n, genesis_nonce(cons, seed))
    table = link_table(cons)
    links = json.dumps(
        {"chain_id": genesis.chain_id.hex(), "links": {str(k): v.hex() for k, v in table.items()}}
    ).encode()
    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    dirs = [node_dir(i) for i in range(n)] + ["ground", "medium"]
    taken = [d for d in dirs if (root / d).exists()]
    if taken:
        raise FileExistsError(f"{root / taken[0]}: a kit is never overwritten")
    for i in range(n):
        d = root / node_dir(i)
        d.mkdir(mode=0o700)
        _write(d / IDENTITY, cons.identities[i].private_bytes())
        _write(d / GENESIS, genesis.encode())
        _write(d / LINKS, links)
    for name in ("ground", "medium"):
        (root / name).mkdir(mode=0o700)
        _write(root / name / LINKS, links)
    return genesis


def load(directory: str | Path, node: int | None = None) -> Kit:
    """The kit in `directory` (a node's when `node` is given: its identity and the genesis
    too). ValueError with the file and what is wrong."""
    d = Path(directory)
    try:
        doc = json.loads((d / LINKS).read_text())
        links = {int(k): bytes.fromhex(v) for k, v in doc["links"].items()}
        chain_id = bytes.fromhex(doc["chain_id"])
    except OSError as err:
        raise ValueError(f"{d / LINKS}: {err.strerror}") from None
    except (ValueError, KeyError, TypeError, AttributeError) as err:
        raise ValueError(f"{d / LINKS}: not a link-key table ({err})") from None
    if any(len(v) != 32 for v in links.values()):
        raise ValueError(f"{d / LINKS}: every link key must be 32 bytes")
    if node is None:
        return Kit(links)
    if node not in links:
        raise ValueError(f"{d / LINKS}: no link key for node {node}")
    try:
        genesis = Genesis.decode((d / GENESIS).read_bytes())
        ident = Identity.from_private_bytes(node, (d / IDENTITY).read_bytes(), genesis.chain_id)
    except OSError as err:
        raise ValueError(f"{d}: {err.filename}: {err.strerror}") from None
    except ValueError as err:
        raise ValueError(f"{d}: {err}") from None
    if genesis.chain_id != chain_id:
        raise ValueError(f"{d / LINKS}: issued for another chain than {d / GENESIS}")
    if dict(genesis.record.members).get(node) != ident.public_bytes:
        raise ValueError(f"{d / IDENTITY}: not the key the genesis names for node {node}")
    return Kit(links, ident, genesis)


__all__ = ["Kit", "issue", "load", "node_dir"]
