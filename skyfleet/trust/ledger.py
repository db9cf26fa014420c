"""The ledger: hash-chained blocks with Merkle roots and checkpoints, in SQLite.

File ledgers run in WAL mode with `synchronous=FULL`; every append is one explicit
`BEGIN IMMEDIATE` … `COMMIT`, so a block (its transactions and, every K blocks, its
checkpoint) is either wholly on disk when `append` returns or absent after a crash.
`path=":memory:"` gives the in-memory ledger used in training.

The file is self-describing: `meta` holds the CA public key, the signed membership record and
the trust parameters, so `verify()` can re-check every hash, signature, QC and checkpoint —
including the contract state digest, by replaying the reputation contract — offline.
"""

from __future__ import annotations

import dataclasses
import json
import sqlite3
from collections.abc import Iterator
from dataclasses import dataclass

from skyfleet.config import TrustConfig
from skyfleet.trust.blocks import (
    GENESIS_PREV,
    Batch,
    Block,
    Checkpoint,
    check_qc,
    check_quorum,
    decode_qc,
    encode_qc,
)
from skyfleet.trust.contract import ReputationContract
from skyfleet.trust.identity import Membership, MembershipRecord, sha256
from skyfleet.trust.tx import TxError, decode_tx, verify_tx

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value BLOB NOT NULL);
CREATE TABLE IF NOT EXISTS blocks (
    height INTEGER PRIMARY KEY, hash BLOB NOT NULL, header BLOB NOT NULL, qc BLOB NOT NULL);
CREATE TABLE IF NOT EXISTS txs (
    height INTEGER NOT NULL, idx INTEGER NOT NULL, body BLOB NOT NULL,
    PRIMARY KEY (height, idx));
CREATE TABLE IF NOT EXISTS checkpoints (
    height INTEGER PRIMARY KEY, block_hash BLOB NOT NULL, state_digest BLOB NOT NULL,
    sigs BLOB NOT NULL);
"""


class LedgerError(Exception):
    """A ledger that cannot be opened or appended to."""


@dataclass(frozen=True)
class VerifyResult:
    ok: bool
    height: int | None = None
    reason: str = ""
    blocks: int = 0

    def line(self) -> str:
        if self.ok:
            return f"ok: {self.blocks} blocks verified"
        where = f"height {self.height}" if self.height is not None else "ledger"
        return f"{where}: {self.reason}"


class Ledger:
    """One node's copy of the chain. Create with `Ledger.create`, reopen with `Ledger.open`."""

    def __init__(self, conn: sqlite3.Connection, path: str) -> None:
        self.conn = conn
        self.path = path
        meta = dict(conn.execute("SELECT key, value FROM meta").fetchall())
        try:
            self.ca_public = bytes(meta["ca_public"])
            self.record = MembershipRecord.decode(bytes(meta["membership"]))
            params = json.loads(bytes(meta["trust_config"]).decode())
            self.n_nodes = int(meta["n_nodes"])
        except (KeyError, ValueError) as err:
            raise LedgerError(f"not a skyfleet ledger (meta: {err})") from err
        self.cfg = TrustConfig(**params)
        self.membership = Membership(self.record, self.ca_public)
        for key in sorted(k for k in meta if k.startswith("membership/")):
            self.membership.extend(MembershipRecord.decode(bytes(meta[key])))
        row = conn.execute(
            "SELECT height, hash FROM blocks ORDER BY height DESC LIMIT 1"
        ).fetchone()
        self.head_height: int
        self.head_hash: bytes
        self.head_height, self.head_hash = (row[0], bytes(row[1])) if row else (-1, GENESIS_PREV)

    @staticmethod
    def _connect(path: str) -> sqlite3.Connection:
        conn = sqlite3.connect(path, isolation_level=None, check_same_thread=False)
        if path != ":memory:":
            conn.execute("PRAGMA journal_mode=WAL")
            conn.execute("PRAGMA synchronous=FULL")
        return conn

    @classmethod
    def create(cls, path: str, record: MembershipRecord, cfg: TrustConfig, n_nodes: int) -> Ledger:
        conn = cls._connect(path)
        conn.executescript(_SCHEMA)
        meta = {
            "ca_public": record.ca_public,
            "membership": record.encode(),
            "trust_config": json.dumps(dataclasses.asdict(cfg), sort_keys=True).encode(),
            "n_nodes": str(n_nodes).encode(),
        }
        conn.execute("BEGIN IMMEDIATE")
        conn.executemany("INSERT OR REPLACE INTO meta VALUES (?, ?)", list(meta.items()))
        conn.execute("COMMIT")
        return cls(conn, path)

    @classmethod
    def open(cls, path: str) -> Ledger:
        try:
            conn = sqlite3.connect(f"file:{path}?mode=rw", uri=True, isolation_level=None)
            conn.execute("PRAGMA journal_mode=WAL")
            conn.execute("PRAGMA synchronous=FULL")
            return cls(conn, path)
        except sqlite3.Error as err:
            raise LedgerError(f"cannot open {path}: {err}") from err

    def close(self) -> None:
        self.conn.close()

    # -- writing ---------------------------------------------------------------------------

    def add_membership(self, record: MembershipRecord) -> None:
        """Record a new membership epoch (a rejoin); earlier epochs still verify history."""
        c = self.conn
        c.execute("BEGIN IMMEDIATE")
        c.execute(
            "INSERT OR REPLACE INTO meta VALUES (?, ?)",
            (f"membership/{record.epoch:08d}", record.encode()),
        )
        c.execute("COMMIT")
        self.membership.extend(record)

    def append(self, block: Block, checkpoint: Checkpoint | None = None) -> None:
        """Append `block` (and its checkpoint) atomically; durable when this returns."""
        if block.height != self.head_height + 1 or block.prev_hash != self.head_hash:
            raise LedgerError(f"block {block.height} does not extend head {self.head_height}")
        c = self.conn
        c.execute("BEGIN IMMEDIATE")
        try:
            c.execute(
                "INSERT INTO blocks VALUES (?, ?, ?, ?)",
                (block.height, block.hash, block.header(), encode_qc(block.qc)),
            )
            c.executemany(
                "INSERT INTO txs VALUES (?, ?, ?)",
                [(block.height, i, t) for i, t in enumerate(block.batch.txs)],
            )
            if checkpoint is not None:
                c.execute(
                    "INSERT INTO checkpoints VALUES (?, ?, ?, ?)",
                    (
                        checkpoint.height,
                        checkpoint.block_hash,
                        checkpoint.state_digest,
                        encode_qc(checkpoint.sigs),
                    ),
                )
            c.execute("COMMIT")
        except BaseException:
            c.execute("ROLLBACK")
            raise
        self.head_height, self.head_hash = block.height, block.hash

    # -- reading ---------------------------------------------------------------------------

    def block(self, height: int) -> Block:
        row = self.conn.execute(
            "SELECT header, qc FROM blocks WHERE height = ?", (height,)
        ).fetchone()
        if row is None:
            raise LedgerError(f"no block at height {height}")
        h = Block.parse_header(bytes(row[0]))
        txs = tuple(
            bytes(r[0])
            for r in self.conn.execute(
                "SELECT body FROM txs WHERE height = ? ORDER BY idx", (height,)
            )
        )
        batch = Batch(h["round"], h["shard"], h["shard_n"], h["time_ms"], txs)
        return Block(
            h["height"], h["prev_hash"], batch, h["view"], h["proposer"], decode_qc(bytes(row[1]))
        )

    def blocks_from(self, height: int) -> Iterator[Block]:
        for h in range(max(height, 0), self.head_height + 1):
            yield self.block(h)

    def latest_checkpoint(self) -> Checkpoint | None:
        row = self.conn.execute(
            "SELECT height, block_hash, state_digest, sigs FROM checkpoints "
            "ORDER BY height DESC LIMIT 1"
        ).fetchone()
        if row is None:
            return None
        return Checkpoint(row[0], bytes(row[1]), bytes(row[2]), decode_qc(bytes(row[3])))

    # -- verification ----------------------------------------------------------------------

    def verify(self) -> VerifyResult:
        """Re-check the whole chain; the first failure names its height."""
        try:
            return self._verify()
        except sqlite3.DatabaseError as err:
            return VerifyResult(False, None, f"unreadable ({err})")

    def _verify(self) -> VerifyResult:
        k = self.cfg.checkpoint_blocks
        mem = self.membership
        contract = ReputationContract(self.n_nodes, self.cfg)
        try:
            heights = [r[0] for r in self.conn.execute("SELECT height FROM blocks ORDER BY height")]
            ckpts = {
                r[0]: (bytes(r[1]), bytes(r[2]), bytes(r[3]))
                for r in self.conn.execute("SELECT * FROM checkpoints")
            }
        except sqlite3.DatabaseError as err:
            return VerifyResult(False, None, f"unreadable ({err})")
        prev = GENESIS_PREV
        for expect, height in enumerate(heights):
            if height != expect:
                return VerifyResult(False, expect, "block missing")
            try:
                row = self.conn.execute(
                    "SELECT hash, header, qc FROM blocks WHERE height = ?", (height,)
                ).fetchone()
                tx_rows = self.conn.execute(
                    "SELECT idx, body FROM txs WHERE height = ? ORDER BY idx", (height,)
                ).fetchall()
            except sqlite3.DatabaseError as err:
                return VerifyResult(False, height, f"unreadable ({err})")
            stored_hash, header, qc_raw = bytes(row[0]), bytes(row[1]), bytes(row[2])
            bad = lambda why, h=height: VerifyResult(False, h, why)  # noqa: E731
            try:
                h = Block.parse_header(header)
                qc = decode_qc(qc_raw)
            except Exception as err:  # struct.error, ValueError
                return bad(f"malformed header or QC ({err})")
            if h["height"] != height:
                return bad(f"header says height {h['height']}")
            if h["prev_hash"] != prev:
                return bad("prev_hash does not match the previous block's hash")
            txs = tuple(bytes(r[1]) for r in tx_rows)
            if [r[0] for r in tx_rows] != list(range(len(txs))) or len(txs) != h["n_tx"]:
                return bad(f"{len(txs)} transactions stored, header says {h['n_tx']}")
            batch = Batch(h["round"], h["shard"], h["shard_n"], h["time_ms"], txs)
            if sha256(b"SKYBLOCK" + header) != stored_hash:
                return bad("block hash does not match its header")
            if batch.merkle_root != h["merkle_root"]:
                return bad("Merkle root does not match the transactions")
            block = Block(height, prev, batch, h["view"], h["proposer"], qc)
            decoded = []
            for i, raw in enumerate(txs):
                try:
                    tx = decode_tx(raw)
                except TxError as err:
                    return bad(f"transaction {i}: {err}")
                if not verify_tx(tx, mem):
                    return bad(f"transaction {i}: signature of node {tx.signer} does not verify")
                decoded.append(tx)
            why = check_qc(block, mem)
            if why:
                return bad(why)
            contract.execute(decoded, height)
            prev = stored_hash
            if height % k == k - 1:
                if height not in ckpts:
                    return bad("checkpoint missing")
                bh, sd, sigs_raw = ckpts.pop(height)
                if bh != stored_hash:
                    return bad("checkpoint block hash does not match the block")
                if sd != contract.state_digest():
                    return bad("checkpoint state digest does not match the replayed contract")
                try:
                    cp = Checkpoint(height, bh, sd, decode_qc(sigs_raw))
                except Exception as err:  # struct.error, ValueError
                    return bad(f"malformed checkpoint signatures ({err})")
                if not cp.sigs:
                    return bad("checkpoint is unsigned")
                # a quorum of the checkpointed block's shard vouches for the state, as its QC
                why = check_quorum(cp.sigs, cp.sign_bytes(), h["shard_n"], mem, "checkpoint")
                if why:
                    return bad(why)
        if ckpts:
            h = min(ckpts)
            return VerifyResult(False, h, "checkpoint without a matching block")
        return VerifyResult(True, None, "", len(heights))
