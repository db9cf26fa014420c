"""Consortium identities: Ed25519 node keys admitted by a membership record signed by a CA key.

Keys come from the operating system's CSPRNG (`Consortium.generate`) and can be written to and
read back from a key store directory (`save` / `load`). `Consortium.deterministic_for_tests`
derives them from an integer seed — anyone who knows the seed knows every key, so it exists
for reproducible tests only and anything that deploys refuses it (`deterministic` is True).

Every signature a node makes is bound to its chain: `Identity.sign` signs
``SKYSIG1 ‖ chain_id ‖ data`` and `Membership.verify` checks the same, with chain_id the hash
of the chain's CA-signed genesis record (`skyfleet.trust.genesis`). A signature from another
run or chain therefore never verifies here. A message or transaction signed by a key that is
not in the current membership record is rejected and counted (`Membership.rejected`).

Verification is memoised per process (`verify_sig`): the simulator holds every replica in one
process, so the same signature reaches many verifiers. A bounded cache of (public key,
signature, signed bytes) triples that verified answers the repeats; a signature this process
made with `Identity.sign` is entered when it is made (Ed25519 is deterministic and a correct
signature always verifies, so that entry is what verifying it would give). Only exact triples
hit: a changed byte, another key or another chain misses and is verified for real, and
failures are never cached. A third party (`skyfleet ledger verify`, a fresh process) verifies
everything itself.

Signing goes through libsodium's `crypto_sign_detached` where the system has libsodium (about
half the cost of the `cryptography` package's call here), else through `cryptography`. Ed25519
signing is deterministic (RFC 8032), so both give the same 64 bytes for the same key and
message — checked on a fixed key when the library is loaded (it is not used otherwise) and in
`tests/test_trust_identity.py` — and no figure depends on which one signed. Verification always
goes through `cryptography`.
"""

from __future__ import annotations

import hashlib
import os
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey
from cryptography.hazmat.primitives.serialization import (
    Encoding,
    NoEncryption,
    PrivateFormat,
    PublicFormat,
)

# trust takes the MAVLink link-key derivation from comms (the keys' table is issued here)
from skyfleet.comms.signing import link_keys

SIG_BYTES = 64
PUB_BYTES = 32
SIG_DOMAIN = b"SKYSIG1"
VERIFIED_CACHE_SIZE = 1 << 15
"""Triples kept by the verified-signature cache (oldest out first): far more than one block
interval makes (a few hundred signatures at N = 20), far less than an episode's."""
_verified: dict[tuple[bytes, bytes, bytes], None] = {}
_pub_keys: dict[bytes, Ed25519PublicKey] = {}


def signed_bytes(chain_id: bytes, data: bytes) -> bytes:
    """What a node key really signs: the domain tag, the chain id (length-prefixed) and data."""
    return SIG_DOMAIN + bytes([len(chain_id)]) + chain_id + data


def sha256(data: bytes) -> bytes:
    return hashlib.sha256(data).digest()


def _pub_bytes(key: Ed25519PublicKey) -> bytes:
    return key.public_bytes(Encoding.Raw, PublicFormat.Raw)


def _private_bytes(key: Ed25519PrivateKey) -> bytes:
    return key.private_bytes(Encoding.Raw, PrivateFormat.Raw, NoEncryption())


SodiumSign = Callable[[bytes, bytes], bytes]
"""(libsodium's 64-byte secret key = seed ‖ public key, message) -> signature."""


def _load_sodium() -> SodiumSign | None:
    """libsodium's detached Ed25519 signing, if the library loads and signs a fixed key's
    message exactly as `cryptography` does; else None."""
    import ctypes.util

    for name in ("libsodium.so.23", "libsodium.so.26", ctypes.util.find_library("sodium")):
        if not name:
            continue
        try:
            lib = ctypes.CDLL(name)
        except OSError:
            continue
        if lib.sodium_init() < 0:
            continue
        fn = lib.crypto_sign_detached
        fn.argtypes = [
            ctypes.c_char_p,
            ctypes.c_void_p,
            ctypes.c_char_p,
            ctypes.c_ulonglong,
            ctypes.c_char_p,
        ]
        fn.restype = ctypes.c_int

        def sign(sk: bytes, msg: bytes, fn=fn) -> bytes:
            out = ctypes.create_string_buffer(SIG_BYTES)
            if fn(out, None, msg, len(msg), sk) != 0:
                raise RuntimeError("crypto_sign_detached failed")
            return out.raw

        key = Ed25519PrivateKey.from_private_bytes(bytes(range(32)))
        probe = b"skyfleet libsodium probe"
        try:
            same = sign(_private_bytes(key) + _pub_bytes(key.public_key()), probe) == key.sign(
                probe
            )
        except RuntimeError:
            same = False
        if same:
            return sign
    return None


_sodium_sign: SodiumSign | None = _load_sodium()


@dataclass
class Identity:
    """A node's signing identity: `node_id` (u16 on the wire), its Ed25519 key, and the chain
    its signatures are bound to (empty until the chain's genesis is made)."""

    node_id: int
    private_key: Ed25519PrivateKey = field(repr=False)
    chain_id: bytes = b""
    _pub: tuple[Ed25519PrivateKey, bytes, bytes] | None = field(
        default=None, repr=False, compare=False, init=False
    )
    """(the key it was derived from, public key, libsodium secret key), made on first use."""

    @classmethod
    def from_seed(cls, node_id: int, seed32: bytes) -> Identity:
        """A key derived from `seed32`: tests and simulated outsiders only."""
        return cls(node_id, Ed25519PrivateKey.from_private_bytes(sha256(b"skyfleet-key" + seed32)))

    @classmethod
    def generate(cls, node_id: int) -> Identity:
        """A fresh key from the operating system's CSPRNG."""
        return cls(node_id, Ed25519PrivateKey.generate())

    def private_bytes(self) -> bytes:
        """The raw 32-byte private key: to hand a node its own key (e.g. to its process)."""
        return self.private_key.private_bytes(Encoding.Raw, PrivateFormat.Raw, NoEncryption())

    @classmethod
    def from_private_bytes(cls, node_id: int, raw: bytes, chain_id: bytes = b"") -> Identity:
        return cls(node_id, Ed25519PrivateKey.from_private_bytes(raw), chain_id)

    def _derived(self) -> tuple[Ed25519PrivateKey, bytes, bytes]:
        key, got = self.private_key, self._pub
        if got is None or got[0] is not key:
            pub = _pub_bytes(key.public_key())
            got = self._pub = (key, pub, _private_bytes(key) + pub)
        return got

    @property
    def public_bytes(self) -> bytes:
        return self._derived()[1]

    def sign(self, data: bytes) -> bytes:
        msg = signed_bytes(self.chain_id, data)
        key, pub, secret = self._derived()
        sig = key.sign(msg) if _sodium_sign is None else _sodium_sign(secret, msg)
        _remember(pub, sig, msg)
        return sig


def _remember(pub: bytes, sig: bytes, data: bytes) -> None:
    if len(_verified) >= VERIFIED_CACHE_SIZE:
        del _verified[next(iter(_verified))]
    _verified[(pub, sig, data)] = None


def verify_sig(pub: bytes, sig: bytes, data: bytes) -> bool:
    """Ed25519 verification of `sig` on `data` under `pub`, memoised (module docstring)."""
    if not (type(pub) is bytes and type(sig) is bytes and type(data) is bytes):
        pub, sig, data = bytes(pub), bytes(sig), bytes(data)  # the cache's keys must hash
    if (pub, sig, data) in _verified:
        return True
    try:
        key = _pub_keys.get(pub)
        if key is None:
            key = Ed25519PublicKey.from_public_bytes(pub)
            if len(_pub_keys) >= VERIFIED_CACHE_SIZE:
                _pub_keys.clear()
            _pub_keys[pub] = key
        key.verify(sig, data)
    except (InvalidSignature, ValueError):
        return False
    _remember(pub, sig, data)
    return True


def clear_verified_cache() -> None:
    """Forget every memoised verification (tests that count real verifications)."""
    _verified.clear()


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
    """The consortium's certificate authority: admits node keys, signs membership records and
    the genesis record."""

    def __init__(self, key: Ed25519PrivateKey) -> None:
        self._key = key
        self.public = _pub_bytes(self._key.public_key())

    @classmethod
    def from_seed(cls, seed32: bytes) -> ConsortiumCA:
        return cls(Ed25519PrivateKey.from_private_bytes(sha256(b"skyfleet-ca" + seed32)))

    @classmethod
    def generate(cls) -> ConsortiumCA:
        return cls(Ed25519PrivateKey.generate())

    def sign(self, data: bytes) -> bytes:
        """A CA signature over `data` (genesis and membership-change records)."""
        return self._key.sign(data)

    def link_master(self, chain_id: bytes, epoch: int) -> bytes:
        """The secret the epoch's MAVLink link keys derive from (`skyfleet.comms.signing`):
        a hash of the CA's signature on (chain id, epoch). Ed25519 signatures are
        deterministic (RFC 8032), so only the CA's key reproduces it."""
        body = b"SKYLINK1" + struct.pack(">H", len(chain_id)) + chain_id + struct.pack(">I", epoch)
        return sha256(b"skyfleet-link-master" + self._key.sign(body))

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

    def __init__(self, record: MembershipRecord, ca_public: bytes, chain_id: bytes = b"") -> None:
        self.ca_public = ca_public
        self.chain_id = chain_id
        self.rejected = 0
        self.rejected_by_reason: dict[str, int] = {}
        self.record = record
        self._keys: dict[int, bytes] = {}
        self._verified_sets: set[bytes] = set()
        self.admit(record)

    def admit(self, record: MembershipRecord) -> None:
        if record.ca_public != self.ca_public or not record.check():
            raise ValueError("membership record is not signed by the consortium CA")
        if record.epoch < self.record.epoch:
            raise ValueError(f"membership epoch {record.epoch} < current {self.record.epoch}")
        self.record = record
        self._keys = dict(record.members)
        self._verified_sets = set()  # keys may have been revoked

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
        msg = signed_bytes(self.chain_id, data)
        if type(sig) is bytes and type(msg) is bytes and (pub, sig, msg) in _verified:
            return True  # verify_sig's memo, without the call (the simulator's common case)
        if not verify_sig(pub, sig, msg):
            self._reject("bad-signature")
            return False
        return True

    def verified_set(self, digest: bytes) -> bool:
        """True if `remember_verified_set(digest)` was called under the current keys: a set of
        signed items (a batch's transactions, named by its digest) that all verified here.
        Only successes are kept, so answering from it changes no rejection count."""
        return digest in self._verified_sets

    def remember_verified_set(self, digest: bytes) -> None:
        if len(self._verified_sets) >= VERIFIED_CACHE_SIZE:
            self._verified_sets.clear()
        self._verified_sets.add(digest)

    def _reject(self, reason: str) -> None:
        self.rejected += 1
        self.rejected_by_reason[reason] = self.rejected_by_reason.get(reason, 0) + 1


@dataclass
class Consortium:
    """A consortium's CA, node identities and the current record; `rejoin` models whitewashing.

    A rejoining insider gets a fresh node id (the old one is revoked); the contract starts the
    new id at min(R_init, old), so leaving and coming back never raises a reputation.
    """

    ca: ConsortiumCA
    identities: dict[int, Identity]
    record: MembershipRecord
    deterministic: bool = False
    """True for seed-derived test keys: refused by anything that deploys."""
    chain_id: bytes = b""

    @classmethod
    def generate(cls, n: int) -> Consortium:
        """Fresh CA and node keys from the operating system's CSPRNG."""
        ca = ConsortiumCA.generate()
        ids = {i: Identity.generate(i) for i in range(n)}
        return cls(ca, ids, ca.issue(0, list(ids.values())))

    @classmethod
    def deterministic_for_tests(cls, n: int, seed: int) -> Consortium:
        """Keys derived from `seed` — recoverable by anyone who knows it. Tests only."""
        ca = ConsortiumCA.from_seed(struct.pack(">Q", seed) * 4)
        ids = {i: Identity.from_seed(i, struct.pack(">QQ", seed, i) * 2) for i in range(n)}
        return cls(ca, ids, ca.issue(0, list(ids.values())), deterministic=True)

    def bind(self, chain_id: bytes) -> None:
        """Bind every identity's signatures (and this consortium's memberships) to a chain."""
        self.chain_id = chain_id
        for ident in self.identities.values():
            ident.chain_id = chain_id

    def membership(self) -> Membership:
        return Membership(self.record, self.ca.public, self.chain_id)

    def link_keys(self) -> dict[int, bytes]:
        """node id → MAVLink link signing key of every current member (this epoch's table)."""
        master = self.ca.link_master(self.chain_id, self.record.epoch)
        return link_keys(master, [n for n, _ in self.record.members])

    def rejoin(self, old_id: int, new_id: int, seed: int) -> Identity:
        if new_id in self.identities:
            raise ValueError(f"node id {new_id} is already admitted")
        del self.identities[old_id]
        ident = (
            Identity.from_seed(new_id, struct.pack(">QQ", seed, new_id) * 2)
            if self.deterministic
            else Identity.generate(new_id)
        )
        ident.chain_id = self.chain_id
        self.identities[new_id] = ident
        self.record = self.ca.issue(self.record.epoch + 1, list(self.identities.values()))
        return ident

    # -- key store ---------------------------------------------------------------------------

    def save(self, directory: str | Path) -> None:
        """Write the CA and node private keys (raw 32 bytes, mode 0600) to `directory`."""
        if self.deterministic:
            raise ValueError("deterministic test keys are not written to a key store")
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        keys = {"ca.key": self.ca._key} | {
            f"node-{i:05d}.key": ident.private_key for i, ident in self.identities.items()
        }
        for name, key in keys.items():
            fd = os.open(d / name, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            with os.fdopen(fd, "wb") as f:
                f.write(_private_bytes(key))

    @classmethod
    def load(cls, directory: str | Path, n: int) -> Consortium:
        """The consortium of a key store written by `save` (nodes 0..n-1 must be there)."""
        d = Path(directory)
        try:
            ca = ConsortiumCA(Ed25519PrivateKey.from_private_bytes((d / "ca.key").read_bytes()))
            ids = {
                i: Identity(
                    i,
                    Ed25519PrivateKey.from_private_bytes((d / f"node-{i:05d}.key").read_bytes()),
                )
                for i in range(n)
            }
        except (OSError, ValueError) as err:
            raise ValueError(f"key store {d}: {err}") from None
        return cls(ca, ids, ca.issue(0, list(ids.values())))
