"""The ledger: hash-chained blocks with Merkle roots, order certificates and checkpoints, in SQLite.

File ledgers run in WAL mode with `synchronous=FULL`; every append is one explicit
`BEGIN IMMEDIATE` … `COMMIT`, so a block (its transactions, its order certificate and, every K
blocks, its checkpoint) is either wholly on disk when `append` returns or absent after a crash.
Inside `with ledger.batch():` the appends (one block interval's blocks) share one such
transaction instead: all of them are on disk when the `with` block ends, none if it raised.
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
from contextlib import contextmanager
from dataclasses import dataclass

from skyfleet.trust.blocks import (
    GENESIS_PREV,
    Block,
    Checkpoint,
    assemble_block,
    decode_qc,
    encode_qc,
)
from skyfleet.trust.entry import LedgerEntry
from skyfleet.trust.genesis import Genesis, MembershipChange
from skyfleet.trust.identity import Membership
from skyfleet.trust.replay import ChainReplay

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
class Head:
    """Where a ledger ended: its last block's height and hash (height −1: no block yet, the
    hash then being the genesis predecessor). Every prefix of a ledger verifies, so a run
    reports its ledgers' heads and `ledger verify --head` pins one: a file cut back, or another
    chain, no longer passes."""

    height: int
    hash: bytes

    def text(self) -> str:
        """``HEIGHT:HEX``, the form `parse` and ``ledger verify --head`` read."""
        return f"{self.height}:{self.hash.hex()}"

    def as_dict(self) -> dict:
        return {"height": self.height, "hash": self.hash.hex()}

    @classmethod
    def parse(cls, text: str) -> Head:
        """``HEIGHT:HEX`` (64 hex digits) → Head; ValueError saying what was expected."""
        height, _, digest = text.partition(":")
        try:
            h, raw = int(height), bytes.fromhex(digest)
        except ValueError:
            h, raw = -2, b""
        if h < -1 or len(raw) != 32:
            raise ValueError("expected HEIGHT:HASH, a block height and 64 hex digits")
        return cls(h, raw)


def head_of(ledger: Ledger) -> dict:
    """A ledger's head as a run's JSON reports it: {"height": …, "hash": hex}."""
    return Head(ledger.head_height, ledger.head_hash).as_dict()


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
        self._batched = False
        """In a `batch()`: appends go into its transaction."""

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
        with self._transaction() as c:
            c.execute("INSERT INTO members (body) VALUES (?)", (change.encode(),))
        self.changes.append(change)
        self.membership.admit(change.record)

    @contextmanager
    def batch(self) -> Iterator[None]:
        """The appends inside are one transaction (see the module docstring); the head goes
        back to where it was if the block raises."""
        if self._batched:
            yield
            return
        head = self.head_height, self.head_hash
        self.conn.execute("BEGIN IMMEDIATE")
        self._batched = True
        try:
            yield
            self.conn.execute("COMMIT")
        except BaseException:
            self.conn.execute("ROLLBACK")
            self.head_height, self.head_hash = head
            raise
        finally:
            self._batched = False

    @contextmanager
    def _transaction(self) -> Iterator[sqlite3.Connection]:
        """One write: its own transaction, or the enclosing `batch()`'s."""
        with self.batch():
            yield self.conn

    def append(self, block: Block, checkpoint: Checkpoint | None = None) -> None:
        """Append `block` (and its checkpoint) atomically; durable when this returns (at the
        end of the enclosing `batch()`, if any)."""
        if block.height != self.head_height + 1 or block.prev_hash != self.head_hash:
            raise LedgerError(f"block {block.height} does not extend head {self.head_height}")
        with self._transaction() as c:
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

    def _checkpoint_where(self, clause: str, args: tuple = ()) -> Checkpoint | None:
        row = self.conn.execute(
            "SELECT height, block_hash, state_digest, sigs FROM checkpoints " + clause, args
        ).fetchone()
        if row is None:
            return None
        return Checkpoint(row[0], bytes(row[1]), bytes(row[2]), decode_qc(bytes(row[3])))

    def checkpoint(self, height: int) -> Checkpoint | None:
        """The checkpoint stored at `height`, if any."""
        return self._checkpoint_where("WHERE height = ?", (height,))

    def latest_checkpoint(self) -> Checkpoint | None:
        return self._checkpoint_where("ORDER BY height DESC LIMIT 1")

    def entry(self, height: int) -> LedgerEntry:
        """Height `height` as a peer needs it: the block, its checkpoint, the membership
        changes that take effect at it."""
        changes = tuple(c for c in self.changes if c.height == height)
        return LedgerEntry(self.block(height), self.checkpoint(height), changes)

    # -- verification ----------------------------------------------------------------------

    def check_head(self, pinned: Head) -> str:
        """Why this ledger does not end at (or extend) the pinned head; "" if it does."""
        mine = Head(self.head_height, self.head_hash)
        if self.head_height < pinned.height:
            return f"ends at height {mine.text()}, short of the pinned head {pinned.text()}"
        at = self.head_hash if pinned.height == self.head_height else None
        if at is None:
            at = self.block(pinned.height).hash if pinned.height >= 0 else GENESIS_PREV
        if at != pinned.hash:
            return f"block {pinned.height} is {at.hex()}, not the pinned head's {pinned.text()}"
        return ""

    def verify(self) -> VerifyResult:
        """Re-check the whole chain; the first failure names its height."""
        try:
            return self._verify()
        except sqlite3.DatabaseError as err:
            return VerifyResult(False, None, f"unreadable ({err})")

    def _verify(self) -> VerifyResult:
        k = self.cfg.checkpoint_blocks
        replay = ChainReplay(self.genesis)
        try:
            heights = [r[0] for r in self.conn.execute("SELECT height FROM blocks ORDER BY height")]
            ckpts = {
                r[0]: (bytes(r[1]), bytes(r[2]), bytes(r[3]))
                for r in self.conn.execute("SELECT * FROM checkpoints")
            }
        except sqlite3.DatabaseError as err:
            return VerifyResult(False, None, f"unreadable ({err})")
        changes = list(self.changes)
        at, why = replay.add_changes(changes)
        if why:
            return VerifyResult(False, at, why)
        for expect, height in enumerate(heights):
            if height != expect:
                return VerifyResult(False, expect, "block missing")
            bad = lambda why, h=height: VerifyResult(False, h, why)  # noqa: E731
            try:
                block, stored_hash = self._read_block(height)
            except (sqlite3.DatabaseError, ValueError, KeyError) as err:
                return bad(f"unreadable or malformed ({err})")
            cp = None
            if height % k == k - 1 and height in ckpts:
                bh, sd, sigs_raw = ckpts.pop(height)
                try:
                    cp = Checkpoint(height, bh, sd, decode_qc(sigs_raw))
                except ValueError as err:
                    return bad(f"malformed checkpoint signatures ({err})")
            refused = replay.check(block, stored_hash, cp)
            if refused:
                return bad(refused)
        confirmed = replay.confirmed
        changes = [c for c in changes if c.height > replay.height - 1]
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
        txs = tuple(bytes(r[1]) for r in tx_rows)
        if [r[0] for r in tx_rows] != list(range(len(txs))):
            raise ValueError("transactions stored out of sequence")
        block = assemble_block(header, txs, decode_qc(bytes(row[2])), decode_qc(bytes(row[3])))
        return block, stored_hash
