"""The genesis record: what a chain is, signed by its consortium CA.

It holds the initial membership, the trust parameters and the contract's settings (the
credibility weighting included) as canonical JSON, and a random nonce, all signed by the CA.
Its hash is the chain id: every node signature is bound to it (`identity.signed_bytes`), so a
signature from another run or chain never verifies, and `ledger verify` takes the parameters
it replays with from this record only — editing them breaks the CA signature.
"""

from __future__ import annotations

import dataclasses
import json
import struct
from dataclasses import dataclass
from typing import Any

from skyfleet.config import TrustConfig
from skyfleet.trust.identity import (
    PUB_BYTES,
    SIG_BYTES,
    Consortium,
    MembershipRecord,
    sha256,
    verify_sig,
)

_MAGIC = b"SKYGEN1\0"
NONCE_BYTES = 16


@dataclass(frozen=True)
class Genesis:
    ca_public: bytes
    record: MembershipRecord
    params: bytes
    """Canonical JSON: {"contract": {...}, "n_nodes": N, "trust": TrustConfig fields}."""
    nonce: bytes
    signature: bytes

    def body(self) -> bytes:
        rec = self.record.encode()
        return (
            _MAGIC
            + self.ca_public
            + self.nonce
            + struct.pack(">I", len(rec))
            + rec
            + struct.pack(">I", len(self.params))
            + self.params
        )

    @property
    def chain_id(self) -> bytes:
        return sha256(b"SKYCHAIN" + self.body())

    def encode(self) -> bytes:
        return self.signature + self.body()

    @classmethod
    def decode(cls, raw: bytes) -> Genesis:
        try:
            sig, body = raw[:SIG_BYTES], raw[SIG_BYTES:]
            if body[:8] != _MAGIC:
                raise ValueError("not a genesis record")
            off = 8
            ca = body[off : off + PUB_BYTES]
            off += PUB_BYTES
            nonce = body[off : off + NONCE_BYTES]
            off += NONCE_BYTES
            (n_rec,) = struct.unpack_from(">I", body, off)
            rec = MembershipRecord.decode(body[off + 4 : off + 4 + n_rec])
            off += 4 + n_rec
            (n_par,) = struct.unpack_from(">I", body, off)
            params = body[off + 4 : off + 4 + n_par]
            if off + 4 + n_par != len(body) or len(params) != n_par:
                raise ValueError("trailing or missing bytes")
        except (struct.error, IndexError) as err:
            raise ValueError(f"malformed genesis record ({err})") from None
        g = cls(bytes(ca), rec, bytes(params), bytes(nonce), bytes(sig))
        if g.encode() != bytes(raw):
            raise ValueError("genesis record is not in canonical form")
        return g

    def check(self) -> bool:
        """The CA signed this body, and the membership record inside is the same CA's."""
        return (
            verify_sig(self.ca_public, self.signature, self.body())
            and self.record.ca_public == self.ca_public
            and self.record.check()
        )

    # -- the signed settings ---------------------------------------------------------------

    def settings(self) -> dict[str, Any]:
        return json.loads(self.params.decode())

    @property
    def trust(self) -> TrustConfig:
        return TrustConfig(**self.settings()["trust"])

    @property
    def n_nodes(self) -> int:
        return int(self.settings()["n_nodes"])

    @property
    def weighted_feedback(self) -> bool:
        return bool(self.settings()["contract"]["weighted_feedback"])


def encode_params(cfg: TrustConfig, n_nodes: int, *, weighted_feedback: bool = True) -> bytes:
    doc = {
        "contract": {"weighted_feedback": bool(weighted_feedback)},
        "n_nodes": int(n_nodes),
        "trust": dataclasses.asdict(cfg),
    }
    return json.dumps(doc, sort_keys=True, separators=(",", ":")).encode()


def make_genesis(
    cons: Consortium,
    cfg: TrustConfig,
    n_nodes: int,
    nonce: bytes,
    *,
    weighted_feedback: bool = True,
) -> Genesis:
    """The CA signs the chain's genesis, and `cons` is bound to its chain id."""
    if len(nonce) != NONCE_BYTES:
        raise ValueError(f"nonce must be {NONCE_BYTES} bytes")
    params = encode_params(cfg, n_nodes, weighted_feedback=weighted_feedback)
    unsigned = Genesis(cons.ca.public, cons.record, params, nonce, b"")
    g = dataclasses.replace(unsigned, signature=cons.ca.sign(unsigned.body()))
    cons.bind(g.chain_id)
    return g


@dataclass(frozen=True)
class MembershipChange:
    """A CA-signed membership change that holds from block `height` on: the record of the new
    epoch, and the rejoin it makes (`old_id` revoked, `new_id` admitted at min(R_init, old)).
    The CA signs the chain id and the height with it, so the change can be neither moved in
    time nor replayed into another chain; replaying the ledger applies it to the contract
    exactly where the live chain did."""

    height: int
    record: MembershipRecord
    old_id: int
    new_id: int
    ca_sig: bytes

    def body(self, chain_id: bytes) -> bytes:
        return (
            b"SKYMCHG1"
            + chain_id
            + struct.pack(">QHH", self.height, self.old_id, self.new_id)
            + self.record.encode()
        )

    def encode(self) -> bytes:
        return (
            self.ca_sig
            + struct.pack(">QHH", self.height, self.old_id, self.new_id)
            + self.record.encode()
        )

    @classmethod
    def decode(cls, raw: bytes) -> MembershipChange:
        try:
            sig = raw[:SIG_BYTES]
            height, old, new = struct.unpack_from(">QHH", raw, SIG_BYTES)
            rec = MembershipRecord.decode(raw[SIG_BYTES + 12 :])
        except (struct.error, IndexError) as err:
            raise ValueError(f"malformed membership change ({err})") from None
        ch = cls(height, rec, old, new, bytes(sig))
        if ch.encode() != bytes(raw):
            raise ValueError("membership change is not in canonical form")
        return ch

    def check(self, ca_public: bytes, chain_id: bytes) -> bool:
        members = dict(self.record.members)
        return (
            verify_sig(ca_public, self.ca_sig, self.body(chain_id))
            and self.record.ca_public == ca_public
            and self.record.check()
            and self.new_id in members
            and self.old_id not in members
        )


def make_change(
    cons: Consortium, height: int, old_id: int, new_id: int, chain_id: bytes
) -> MembershipChange:
    """The CA signs the consortium's current record as the change `old_id` → `new_id`."""
    unsigned = MembershipChange(height, cons.record, old_id, new_id, b"")
    return dataclasses.replace(unsigned, ca_sig=cons.ca.sign(unsigned.body(chain_id)))
