"""Batches, blocks, quorum certificates and checkpoints: the shared wire/ledger formats.

A shard's PBFT instance agrees on a `Batch` (round, shard, its size, a timestamp and the
ordered transactions); its digest is what prepare/commit votes sign. A committed batch is
placed in the global chain as a `Block` at the next height, hash-linked to the previous block
and carrying the commit quorum certificate (QC), so a ledger can be re-verified offline.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from functools import cached_property

from skyfleet.config import TrustConfig
from skyfleet.trust.identity import Membership, sha256
from skyfleet.trust.merkle import merkle_root
from skyfleet.trust.tx import TxError, decode_tx, verify_tx

GENESIS_PREV = b"\x00" * 32
_HEADER_FMT = ">Q32s32sQIHHIHI"  # height prev merkle time_ms round shard shard_n view proposer n_tx
HEADER_BYTES = struct.calcsize(_HEADER_FMT)


def fault_bound(n: int) -> int:
    """Largest f with n ≥ 3f + 1."""
    return max((n - 1) // 3, 0)


def quorum(n: int, f: int | None = None) -> int:
    """Votes needed so any two quorums share an honest replica: ⌈(n + f + 1)/2⌉ (2f+1 at
    n = 3f+1)."""
    f = fault_bound(n) if f is None else f
    return math.ceil((n + f + 1) / 2)


def vote_bytes(phase: bytes, round_: int, shard: int, view: int, digest: bytes) -> bytes:
    """What a PREPARE/COMMIT vote signs."""
    return b"SKYVOTE1" + phase + struct.pack(">IHI", round_, shard, view) + digest


@dataclass(frozen=True)
class Batch:
    """Immutable, so its Merkle root and digest are computed once per object (every replica
    of a shard shares the primary's `Batch`)."""

    round: int
    shard: int
    shard_n: int
    time_ms: int
    txs: tuple[bytes, ...]

    @cached_property
    def merkle_root(self) -> bytes:
        return merkle_root(list(self.txs))

    @cached_property
    def digest(self) -> bytes:
        return sha256(
            b"SKYBATCH"
            + struct.pack(">IHHQ", self.round, self.shard, self.shard_n, self.time_ms)
            + self.merkle_root
        )

    @cached_property
    def _wire_bytes(self) -> int:
        return 16 + sum(len(t) for t in self.txs)

    def wire_bytes(self) -> int:
        return self._wire_bytes


@dataclass(frozen=True)
class Block:
    height: int
    prev_hash: bytes
    batch: Batch
    view: int
    proposer: int
    qc: tuple[tuple[int, bytes], ...]
    order_sigs: tuple[tuple[int, bytes], ...] = ()
    """The order certificate: a quorum of the shard signs `order_bytes(height, prev, hash)`
    once the block's place in the chain is fixed (the commit QC covers only the batch), so a
    removed, reordered or duplicated block fails at its exact height."""

    def order_bytes(self) -> bytes:
        return order_bytes(self.height, self.prev_hash, self.hash)

    def header(self) -> bytes:
        b = self.batch
        return struct.pack(
            _HEADER_FMT,
            self.height,
            self.prev_hash,
            b.merkle_root,
            b.time_ms,
            b.round,
            b.shard,
            b.shard_n,
            self.view,
            self.proposer,
            len(b.txs),
        )

    @cached_property
    def hash(self) -> bytes:
        return sha256(b"SKYBLOCK" + self.header())

    @staticmethod
    def parse_header(raw: bytes) -> dict:
        v = struct.unpack(_HEADER_FMT, raw)
        keys = (
            "height",
            "prev_hash",
            "merkle_root",
            "time_ms",
            "round",
            "shard",
            "shard_n",
            "view",
            "proposer",
            "n_tx",
        )
        return dict(zip(keys, v, strict=True))


def encode_qc(qc: tuple[tuple[int, bytes], ...]) -> bytes:
    return b"".join(struct.pack(">H", nid) + sig for nid, sig in qc)


def decode_qc(raw: bytes) -> tuple[tuple[int, bytes], ...]:
    if len(raw) % 66:
        raise ValueError(f"QC length {len(raw)} is not a multiple of 66")
    return tuple(
        (struct.unpack_from(">H", raw, i)[0], bytes(raw[i + 2 : i + 66]))
        for i in range(0, len(raw), 66)
    )


def check_quorum(
    sigs: tuple[tuple[int, bytes], ...], msg: bytes, n: int, membership: Membership, what: str
) -> str | None:
    """None if `sigs` holds a quorum (2f+1 of `n`) of distinct member signatures that all
    verify on `msg`; else why not, naming `what` was signed."""
    need = quorum(n)
    signers = {nid for nid, _ in sigs}
    if len(signers) != len(sigs):
        return f"{what} has duplicate signers"
    if len(signers) < need:
        return f"{what} has {len(signers)} signatures, quorum is {need} of {n}"
    for nid, sig in sigs:
        if not membership.verify(nid, sig, msg):
            return f"{what} signature of node {nid} does not verify"
    return None


def check_qc(block: Block, membership: Membership) -> str | None:
    """None if the QC holds a quorum of distinct, valid member COMMIT signatures."""
    b = block.batch
    msg = vote_bytes(b"C", b.round, b.shard, block.view, b.digest)
    return check_quorum(block.qc, msg, b.shard_n, membership, "QC")


def order_bytes(height: int, prev_hash: bytes, block_hash: bytes) -> bytes:
    return b"SKYORDR1" + struct.pack(">Q", height) + prev_hash + block_hash


def check_order(block: Block, membership: Membership) -> str | None:
    """None if the block's order certificate is a quorum of its shard size."""
    return check_quorum(
        block.order_sigs, block.order_bytes(), block.batch.shard_n, membership, "order certificate"
    )


def check_block(
    block: Block, membership: Membership, cfg: TrustConfig, *, order: bool = True
) -> str | None:
    """Everything a block must satisfy on its own, whoever serves it (the ledger on disk, a
    peer in fast sync or a partition merge); None if it does. The shard size must lie between
    the signed parameters' 3f+1 and the members in force — the header's claim alone never
    sets the quorum, so a QC always needs a quorum of a real shard. Every transaction decodes
    canonically and is signed by an admitted member."""
    b = block.batch
    lo, hi = 3 * cfg.shard_f + 1, len(membership.record.members)
    if not lo <= b.shard_n <= max(hi, lo):
        return f"shard size {b.shard_n} outside [{lo}, {max(hi, lo)}] (3f+1 to the members)"
    why = check_qc(block, membership)
    if why:
        return why
    if order:
        why = check_order(block, membership)
        if why:
            return why
    for i, raw in enumerate(b.txs):
        try:
            tx = decode_tx(raw)
        except TxError as err:
            return f"transaction {i}: {err}"
        if not verify_tx(tx, membership):
            return f"transaction {i}: signature of node {tx.signer} does not verify"
    return None


def checkpoint_bytes(height: int, block_hash: bytes, state_digest: bytes) -> bytes:
    return b"SKYCKPT1" + struct.pack(">Q", height) + block_hash + state_digest


@dataclass(frozen=True)
class Checkpoint:
    """State checkpoint after block `height`: the block hash and the contract state digest,
    signed by the replicas that vouch for it."""

    height: int
    block_hash: bytes
    state_digest: bytes
    sigs: tuple[tuple[int, bytes], ...]

    def sign_bytes(self) -> bytes:
        return checkpoint_bytes(self.height, self.block_hash, self.state_digest)


def assemble_block(
    header: bytes,
    txs: tuple[bytes, ...],
    qc: tuple[tuple[int, bytes], ...],
    order_sigs: tuple[tuple[int, bytes], ...],
) -> Block:
    """A block from its stored or received parts; ValueError unless the header parses, names
    as many transactions as there are, matches their Merkle root and is in canonical form."""
    try:
        h = Block.parse_header(header)
    except struct.error as err:
        raise ValueError(f"header: {err}") from None
    if len(txs) != h["n_tx"]:
        raise ValueError(f"{len(txs)} transactions stored, header says {h['n_tx']}")
    batch = Batch(h["round"], h["shard"], h["shard_n"], h["time_ms"], txs)
    if batch.merkle_root != h["merkle_root"]:
        raise ValueError("Merkle root does not match the transactions")
    block = Block(h["height"], h["prev_hash"], batch, h["view"], h["proposer"], qc, order_sigs)
    if block.header() != header:
        raise ValueError("header is not in canonical form")
    return block
