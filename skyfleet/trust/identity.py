"""Consortium identities: Ed25519 node keys admitted by a membership record signed by a CA key.

Keys are derived deterministically from a seed (`random.Random` / `np.random.Generator` bytes),
so a scenario recreates the same consortium. A message or transaction signed by a key that is
not in the current membership record is rejected and counted (`Membership.rejected`).
"""

from __future__ import annotations

import hashlib
import struct
from dataclasses import dataclass, field

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey
from cryptography.hazmat.primitives.serialization import Encoding, PublicFormat

SIG_BYTES = 64
PUB_BYTES = 32


def sha256(data: bytes) -> bytes:
    return hashlib.sha256(data).digest()


def _pub_bytes(key: Ed25519PublicKey) -> bytes:
    return key.public_bytes(Encoding.Raw, PublicFormat.Raw)


@dataclass
class Identity:
    """A node's signing identity: `node_id` (u16 on the wire) and its Ed25519 key."""

    node_id: int
    private_key: Ed25519PrivateKey = field(repr=False)

    @classmethod
    def from_seed(cls, node_id: int, seed32: bytes) -> Identity:
        return cls(node_id, Ed25519PrivateKey.from_private_bytes(sha256(b"skyfleet-key" + seed32)))

    @property
    def public_bytes(self) -> bytes:
        return _pub_bytes(self.private_key.public_key())

    def sign(self, data: bytes) -> bytes:
        return self.private_key.sign(data)


def verify_sig(pub: bytes, sig: bytes, data: bytes) -> bool:
    try:
        Ed25519PublicKey.from_public_bytes(pub).verify(sig, data)
        return True
    except (InvalidSignature, ValueError):
        return False


@dataclass(frozen=True)
class MembershipRecord:
    """Epoch-numbered list of (node_id, public key), signed by the consortium CA."""

    epoch: int
    members: tuple[tuple[int, bytes], ...]
    ca_public: bytes
    signature: bytes

    def body(self) -> bytes:
        return encode_membership_body(self.epoch, self.members)

    def encode(self) -> bytes:
        return self.ca_public + self.signature + self.body()

    @classmethod
    def decode(cls, raw: bytes) -> MembershipRecord:
        ca, sig, body = raw[:PUB_BYTES], raw[PUB_BYTES : PUB_BYTES + SIG_BYTES], raw[96:]
        if body[:8] != b"SKYMEMB1":
            raise ValueError("not a membership record")
        epoch, count = struct.unpack_from(">II", body, 8)
        members = []
        off = 16
        for _ in range(count):
            (nid,) = struct.unpack_from(">H", body, off)
            members.append((nid, bytes(body[off + 2 : off + 2 + PUB_BYTES])))
            off += 2 + PUB_BYTES
        return cls(epoch, tuple(members), bytes(ca), bytes(sig))

    def check(self) -> bool:
        return verify_sig(self.ca_public, self.signature, self.body())


def encode_membership_body(epoch: int, members: tuple[tuple[int, bytes], ...]) -> bytes:
    out = [b"SKYMEMB1", struct.pack(">II", epoch, len(members))]
    for nid, pub in sorted(members):
        out.append(struct.pack(">H", nid) + pub)
    return b"".join(out)


class ConsortiumCA:
    """The scenario's certificate authority: admits node keys and signs membership records."""

    def __init__(self, seed32: bytes) -> None:
        self._key = Ed25519PrivateKey.from_private_bytes(sha256(b"skyfleet-ca" + seed32))
        self.public = _pub_bytes(self._key.public_key())

    def issue(self, epoch: int, identities: list[Identity] | dict[int, bytes]) -> MembershipRecord:
        if isinstance(identities, dict):
            members = tuple(sorted(identities.items()))
        else:
            members = tuple(sorted((i.node_id, i.public_bytes) for i in identities))
        sig = self._key.sign(encode_membership_body(epoch, members))
        return MembershipRecord(epoch, members, self.public, sig)


class Membership:
    """The verifier every node runs: maps node_id → admitted key; counts rejected inputs.

    `rejected` counts messages/transactions from unknown ids or with bad signatures (Sybil
    identities and forgeries land here); `admit` replaces the record (a new epoch).
    """

    def __init__(self, record: MembershipRecord, ca_public: bytes) -> None:
        self.ca_public = ca_public
        self.rejected = 0
        self.rejected_by_reason: dict[str, int] = {}
        self.record = record
        self._keys: dict[int, bytes] = {}
        self.admit(record)

    def admit(self, record: MembershipRecord) -> None:
        if record.ca_public != self.ca_public or not record.check():
            raise ValueError("membership record is not signed by the consortium CA")
        if record.epoch < self.record.epoch:
            raise ValueError(f"membership epoch {record.epoch} < current {self.record.epoch}")
        self.record = record
        self._keys = dict(record.members)

    def extend(self, record: MembershipRecord) -> None:
        """Also accept the keys of `record` (CA-checked) without revoking current ones — used
        to verify history signed under earlier epochs."""
        if record.ca_public != self.ca_public or not record.check():
            raise ValueError("membership record is not signed by the consortium CA")
        for nid, pub in record.members:
            self._keys.setdefault(nid, pub)

    def is_member(self, node_id: int) -> bool:
        return node_id in self._keys

    def key(self, node_id: int) -> bytes | None:
        return self._keys.get(node_id)

    def verify(self, node_id: int, sig: bytes, data: bytes) -> bool:
        pub = self._keys.get(node_id)
        if pub is None:
            self._reject("unknown-identity")
            return False
        if not verify_sig(pub, sig, data):
            self._reject("bad-signature")
            return False
        return True

    def _reject(self, reason: str) -> None:
        self.rejected += 1
        self.rejected_by_reason[reason] = self.rejected_by_reason.get(reason, 0) + 1


@dataclass
class Consortium:
    """A scenario's CA, node identities and the current record; `rejoin` models whitewashing.

    A rejoining insider gets a fresh node id (the old one is revoked); the contract starts the
    new id at R_init, so leaving and coming back never raises a reputation.
    """

    ca: ConsortiumCA
    identities: dict[int, Identity]
    record: MembershipRecord

    @classmethod
    def create(cls, n: int, seed: int) -> Consortium:
        ca = ConsortiumCA(struct.pack(">Q", seed) * 4)
        ids = {i: Identity.from_seed(i, struct.pack(">QQ", seed, i) * 2) for i in range(n)}
        return cls(ca, ids, ca.issue(0, list(ids.values())))

    def membership(self) -> Membership:
        return Membership(self.record, self.ca.public)

    def rejoin(self, old_id: int, new_id: int, seed: int) -> Identity:
        if new_id in self.identities:
            raise ValueError(f"node id {new_id} is already admitted")
        del self.identities[old_id]
        ident = Identity.from_seed(new_id, struct.pack(">QQ", seed, new_id) * 2)
        self.identities[new_id] = ident
        self.record = self.ca.issue(self.record.epoch + 1, list(self.identities.values()))
        return ident
