"""Key and identity handling of a `TrustLayer`: where the consortium's keys come from (fresh,
a key store, or seed-derived test keys), the genesis nonce that goes with them, and an
insider's rejoin under a new identity (CA-signed change on the ledger, admitted by every
contract state the layer holds)."""

from __future__ import annotations

import os
from collections.abc import Iterable

from skyfleet.trust.contract import ReputationContract
from skyfleet.trust.genesis import NONCE_BYTES, make_change
from skyfleet.trust.identity import Consortium, Membership, sha256
from skyfleet.trust.ledger import Ledger

DETERMINISTIC_KEYS = "deterministic-test-keys"


def make_consortium(n: int, seed: int, keys: str | None) -> Consortium:
    """The consortium of `TrustLayer(keys=...)`: fresh CSPRNG keys (None), a key store
    directory (loaded, or created with fresh keys), or seed-derived test keys."""
    if keys == DETERMINISTIC_KEYS:
        return Consortium.deterministic_for_tests(n, seed)
    if keys is None:
        return Consortium.generate(n)
    if os.path.exists(os.path.join(keys, "ca.key")):
        return Consortium.load(keys, n)
    cons = Consortium.generate(n)
    cons.save(keys)
    return cons


def genesis_nonce(consortium: Consortium, seed: int) -> bytes:
    """Seed-derived for test keys (reproducible), else from the OS CSPRNG."""
    if consortium.deterministic:
        return sha256(b"genesis-nonce" + seed.to_bytes(8, "big"))[:NONCE_BYTES]
    return os.urandom(NONCE_BYTES)


def rejoin(
    consortium: Consortium,
    membership: Membership,
    ledger: Ledger,
    chain_id: bytes,
    seed: int,
    old_id: int,
) -> int:
    """Revoke `old_id`, admit a fresh identity under the next id and put the CA-signed change
    on the ledger at its next height; returns the new id."""
    new_id = max(consortium.identities) + 1
    consortium.rejoin(old_id, new_id, seed)
    membership.admit(consortium.record)
    change = make_change(consortium, ledger.head_height + 1, old_id, new_id, chain_id)
    ledger.add_membership_change(change)
    return new_id


def admit_everywhere(contracts: Iterable[ReputationContract], new_id: int, old_id: int) -> None:
    """Every distinct contract state (one object may be held twice) admits the rejoined node
    at min(R_init, its old reputation)."""
    done: set[int] = set()
    for c in contracts:
        if id(c) not in done:
            done.add(id(c))
            c.admit_new(new_id, rejoin_of=old_id)
