"""One ledger height as bytes for the wire: the block, its checkpoint (every K blocks) and the
CA-signed membership changes that take effect at it — what a replica needs to append it.

Layout (big-endian): the block header; u16 n and n × 66-byte commit QC entries; u16 n and the
order certificate; u16 n and, per transaction, u16 length + bytes; u8 0/1 and, if 1, the
checkpoint (u64 height, 32-byte block hash, 32-byte state digest, u16 n, n × 66 bytes); u8 n
and, per membership change, u16 length + its encoding. `decode_entry` accepts only that form
(every length consumed, the block canonical); it checks no signature — the replica's
`ChainReplay` does.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from skyfleet.trust.blocks import (
    HEADER_BYTES,
    Block,
    Checkpoint,
    assemble_block,
    decode_qc,
    encode_qc,
)
from skyfleet.trust.genesis import MembershipChange


@dataclass(frozen=True)
class LedgerEntry:
    block: Block
    checkpoint: Checkpoint | None = None
    changes: tuple[MembershipChange, ...] = ()

    @property
    def height(self) -> int:
        return self.block.height


def _u16_list(items: list[bytes]) -> bytes:
    return struct.pack(">H", len(items)) + b"".join(struct.pack(">H", len(x)) + x for x in items)


def encode_entry(e: LedgerEntry) -> bytes:
    b = e.block
    out = [b.header()]
    for qc in (b.qc, b.order_sigs):
        out.append(struct.pack(">H", len(qc)) + encode_qc(qc))
    out.append(_u16_list(list(b.batch.txs)))
    cp = e.checkpoint
    if cp is None:
        out.append(b"\x00")
    else:
        out.append(
            b"\x01"
            + struct.pack(">Q", cp.height)
            + cp.block_hash
            + cp.state_digest
            + struct.pack(">H", len(cp.sigs))
            + encode_qc(cp.sigs)
        )
    changes = [c.encode() for c in e.changes]
    out.append(struct.pack(">B", len(changes)))
    out.append(b"".join(struct.pack(">H", len(c)) + c for c in changes))
    return b"".join(out)


class _Reader:
    def __init__(self, raw: bytes) -> None:
        self.raw, self.at = raw, 0

    def take(self, n: int) -> bytes:
        if self.at + n > len(self.raw):
            raise ValueError(f"entry truncated at byte {self.at} (wanted {n} more)")
        out = self.raw[self.at : self.at + n]
        self.at += n
        return out

    def num(self, fmt: str) -> int:
        return struct.unpack(fmt, self.take(struct.calcsize(fmt)))[0]

    def sigs(self) -> tuple[tuple[int, bytes], ...]:
        return decode_qc(self.take(66 * self.num(">H")))


def decode_entry(raw: bytes) -> LedgerEntry:
    """The entry `encode_entry` made; ValueError for anything else."""
    r = _Reader(bytes(raw))
    header = r.take(HEADER_BYTES)
    qc, order = r.sigs(), r.sigs()
    txs = tuple(r.take(r.num(">H")) for _ in range(r.num(">H")))
    block = assemble_block(header, txs, qc, order)
    cp = None
    flag = r.num(">B")
    if flag not in (0, 1):
        raise ValueError(f"checkpoint flag {flag}, expected 0 or 1")
    if flag:
        height = r.num(">Q")
        cp = Checkpoint(height, r.take(32), r.take(32), r.sigs())
    changes = tuple(MembershipChange.decode(r.take(r.num(">H"))) for _ in range(r.num(">B")))
    if r.at != len(r.raw):
        raise ValueError(f"{len(r.raw) - r.at} bytes after the entry")
    return LedgerEntry(block, cp, changes)


__all__ = ["LedgerEntry", "decode_entry", "encode_entry"]
