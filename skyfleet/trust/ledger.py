"""The ledger: hash-chained blocks with Merkle roots, order certificates and checkpoints, in SQLite.

File ledgers run in WAL mode with `synchronous=FULL`; every append is one explicit
`BEGIN IMMEDIATE` … `COMMIT`, so a block (its transactions, its order certificate and, every K
blocks, its checkpoint) is either wholly on disk when `append` returns or absent after a crash.
`path=":memory:"` gives the in-memory ledger used in training.

The file is self-describing: `meta` holds the CA-signed genesis record (initial membership,
trust parameters, contract settings; its hash is the chain id every signature is bound to) and
the `members` table the CA-signed membership changes, each with the height from which it
holds. `verify()` uses nothing else: it re-checks every hash, signature, commit QC, order
certificate and checkpoint — including the contract state digest, by replaying the
reputation contract — offline, and says how far a quorum-signed checkpoint reaches.
"""

from __future__ import annotations

import sqlite3
from collections.abc import Iterator
from dataclasses import dataclass

from skyfleet.trust.blocks import (
    GENESIS_PREV,
    Batch,
    Block,
    Checkpoint,
    check_block,
    check_quorum,
    decode_qc,
    encode_qc,
)
from skyfleet.trust.contract import ReputationContract
from skyfleet.trust.genesis import Genesis, MembershipChange
from skyfleet.trust.identity import Membership
from skyfleet.trust.tx import decode_tx

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value BLOB NOT NULL);
CREATE TABLE IF NOT EXISTS blocks (
    height INTEGER PRIMARY KEY, hash BLOB NOT NULL, header BLOB NOT NULL, qc BLOB NOT NULL,
    order_sigs BLOB NOT NULL);
CREATE TABLE IF NOT EXISTS txs (
    height INTEGER NOT NULL, idx INTEGER NOT NULL, body BLOB NOT NULL,
    PRIMARY KEY (height, idx));
CREATE TABLE IF NOT EXISTS checkpoints (
    height INTEGER PRIMARY KEY, block_hash BLOB NOT NULL, state_digest BLOB NOT NULL,
    sigs BLOB NOT NULL);
CREATE TABLE IF NOT EXISTS members (seq INTEGER PRIMARY KEY, body BLOB NOT NULL);
"""


class LedgerError(Exception):
    """A ledger that cannot be opened or appended to."""


@dataclass(frozen=True)
class VerifyResult:
    ok: bool
    height: int | None = None
    reason: str = ""
    blocks: int = 0
    confirmed_height: int = -1
    """Last height covered by a quorum-signed checkpoint (−1: none yet)."""

    @property
    def unconfirmed(self) -> range:
        """Heights after the last quorum-signed checkpoint: their order is signed, the state
        after them is not yet, and a cut-off tail after them cannot be detected."""
        return range(self.confirmed_height + 1, self.blocks)

    def line(self) -> str:
        if not self.ok:
            where = f"height {self.height}" if self.height is not None else "ledger"
            return f"{where}: {self.reason}"
        u = self.unconfirmed
        cp = (
            f"checkpointed through height {self.confirmed_height}"
            if self.confirmed_height >= 0
            else "no checkpoint yet"
        )
        tail = f"; heights {u.start}-{u.stop - 1} unconfirmed" if len(u) else ""
        return f"ok: {self.blocks} blocks verified, {cp}{tail}"


class Ledger:
    """One node's copy of the chain. Create with `Ledger.create`, reopen with `Ledger.open`."""

    def __init__(self, conn: sqlite3.Connection, path: str) -> None:
        self.conn = conn
        self.path = path
        try:
            meta = dict(conn.execute("SELECT key, value FROM meta").fetchall())
            self.genesis = Genesis.decode(bytes(meta["genesis"]))
            changes = [
                MembershipChange.decode(bytes(r[0]))
                for r in conn.execute("SELECT body FROM members ORDER BY seq")
            ]
        except (KeyError, ValueError, sqlite3.DatabaseError) as err:
            raise LedgerError(f"not a skyfleet ledger (meta: {err})") from err
        if not self.genesis.check():
            raise LedgerError("not a skyfleet ledger (genesis record not signed by its CA)")
        g = self.genesis
        self.chain_id = g.chain_id
        self.cfg = g.trust
        self.n_nodes = g.n_nodes
        self.weighted_feedback = g.weighted_feedback
        self.ca_public = g.ca_public
        self.changes = changes
        """Membership changes in order (each CA-signed with its height)."""
        self.membership = Membership(g.record, g.ca_public, g.chain_id)
        for ch in changes:
            if ch.check(g.ca_public, g.chain_id):
                self.membership.admit(ch.record)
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
    def create(cls, path: str, genesis: Genesis) -> Ledger:
        conn = cls._connect(path)
        conn.executescript(_SCHEMA)
        conn.execute("BEGIN IMMEDIATE")
        conn.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)", ("genesis", genesis.encode()))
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

    def add_membership_change(self, change: MembershipChange) -> None:
        """Record a CA-signed membership change (a rejoin: the old id revoked, a new one
        admitted) that holds from block `change.height` on."""
        if change.height != self.head_height + 1:
            raise LedgerError(
                f"membership change at {change.height}, next block is {self.head_height + 1}"
            )
        c = self.conn
        c.execute("BEGIN IMMEDIATE")
        c.execute("INSERT INTO members (body) VALUES (?)", (change.encode(),))
        c.execute("COMMIT")
        self.changes.append(change)
        self.membership.admit(change.record)

    def append(self, block: Block, checkpoint: Checkpoint | None = None) -> None:
        """Append `block` (and its checkpoint) atomically; durable when this returns."""
        if block.height != self.head_height + 1 or block.prev_hash != self.head_hash:
            raise LedgerError(f"block {block.height} does not extend head {self.head_height}")
        c = self.conn
        c.execute("BEGIN IMMEDIATE")
        try:
            c.execute(
                "INSERT INTO blocks VALUES (?, ?, ?, ?, ?)",
                (
                    block.height,
                    block.hash,
                    block.header(),
                    encode_qc(block.qc),
                    encode_qc(block.order_sigs),
                ),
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
        try:
            return self._read_block(height)[0]
        except ValueError as err:
            raise LedgerError(f"block {height}: {err}") from None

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
        g = self.genesis
        mem = Membership(g.record, g.ca_public, g.chain_id)
        contract = ReputationContract(self.n_nodes, self.cfg, weighted=self.weighted_feedback)
        try:
            heights = [r[0] for r in self.conn.execute("SELECT height FROM blocks ORDER BY height")]
            ckpts = {
                r[0]: (bytes(r[1]), bytes(r[2]), bytes(r[3]))
                for r in self.conn.execute("SELECT * FROM checkpoints")
            }
        except sqlite3.DatabaseError as err:
            return VerifyResult(False, None, f"unreadable ({err})")
        changes = list(self.changes)
        for ch in changes:
            if not ch.check(g.ca_public, g.chain_id):
                return VerifyResult(False, ch.height, "membership change not signed by the CA")
        if [c.height for c in changes] != sorted(c.height for c in changes):
            return VerifyResult(False, None, "membership changes out of order")
        prev = GENESIS_PREV
        slots: set[tuple[int, int]] = set()
        digests: set[bytes] = set()
        confirmed = -1
        for expect, height in enumerate(heights):
            if height != expect:
                return VerifyResult(False, expect, "block missing")
            bad = lambda why, h=height: VerifyResult(False, h, why)  # noqa: E731
            while changes and changes[0].height <= height:
                ch = changes.pop(0)
                mem.admit(ch.record)  # a revoked key verifies only before its revocation
                contract.admit_new(ch.new_id, rejoin_of=ch.old_id)
            try:
                block, stored_hash = self._read_block(height)
            except (sqlite3.DatabaseError, ValueError, KeyError) as err:
                return bad(f"unreadable or malformed ({err})")
            if block.height != height:
                return bad(f"header says height {block.height}")
            if block.prev_hash != prev:
                return bad("prev_hash does not match the previous block's hash")
            if block.hash != stored_hash:
                return bad("block hash does not match its header")
            why = check_block(block, mem, self.cfg)
            if why:
                return bad(why)
            b = block.batch
            if (b.round, b.shard) in slots:
                return bad(f"a second block for (round, shard) = ({b.round}, {b.shard})")
            if b.digest in digests:
                return bad("batch already in the chain")
            slots.add((b.round, b.shard))
            digests.add(b.digest)
            contract.execute([decode_tx(t) for t in b.txs], height)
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
                except ValueError as err:
                    return bad(f"malformed checkpoint signatures ({err})")
                if not cp.sigs:
                    return bad("checkpoint is unsigned")
                # a quorum of the checkpointed block's shard vouches for the state, as its QC
                why = check_quorum(cp.sigs, cp.sign_bytes(), b.shard_n, mem, "checkpoint")
                if why:
                    return bad(why)
                confirmed = height
        if ckpts:
            return VerifyResult(False, min(ckpts), "checkpoint without a matching block")
        if changes:
            return VerifyResult(False, changes[0].height, "membership change after the head")
        return VerifyResult(True, None, "", len(heights), confirmed)

    def _read_block(self, height: int) -> tuple[Block, bytes]:
        """The stored block at `height` and its stored hash; ValueError if malformed,
        LedgerError if absent."""
        row = self.conn.execute(
            "SELECT hash, header, qc, order_sigs FROM blocks WHERE height = ?", (height,)
        ).fetchone()
        if row is None:
            raise LedgerError(f"no block at height {height}")
        tx_rows = self.conn.execute(
            "SELECT idx, body FROM txs WHERE height = ? ORDER BY idx", (height,)
        ).fetchall()
        stored_hash, header = bytes(row[0]), bytes(row[1])
        try:
            h = Block.parse_header(header)
        except Exception as err:  # struct.error
            raise ValueError(f"header: {err}") from None
        txs = tuple(bytes(r[1]) for r in tx_rows)
        if [r[0] for r in tx_rows] != list(range(len(txs))) or len(txs) != h["n_tx"]:
            raise ValueError(f"{len(txs)} transactions stored, header says {h['n_tx']}")
        batch = Batch(h["round"], h["shard"], h["shard_n"], h["time_ms"], txs)
        if batch.merkle_root != h["merkle_root"]:
            raise ValueError("Merkle root does not match the transactions")
        block = Block(
            h["height"],
            h["prev_hash"],
            batch,
            h["view"],
            h["proposer"],
            decode_qc(bytes(row[2])),
            decode_qc(bytes(row[3])),
        )
        if block.header() != header:
            raise ValueError("header is not in canonical form")
        return block, stored_hash
