"""One node's copy of the chain in the SIL swarm: its own SQLite ledger, filled with blocks
that reach it over the medium and checked by the rules `ledger verify` applies.

A node gets a block in one of two ways:

* **from consensus** (`seed`): the node's own replica (`swarm.consensus`) assembled it from
  its shard's decision and ORDER (and CHECKPOINT) votes, and the first f+1 members send it
  on to every other node (`push`), as the fast path's dissemination does;
* **from a peer** (`on_block`): every beacon carries the sender's ledger height; a node that
  hears of a longer ledger asks that peer for the missing heights (`SyncRequest`, at most
  `batch` at a time; a new request when the last one is older than `retry_s`), and the peer
  answers with one `BlockOffer` per height (the entry as a `SKY_CHUNK` object).

A restarted node reopens its ledger file (`resume`) and replays what it holds through the same
checks (`restore`) before it asks its peers for what it missed.

Either way the entry goes through `trust.replay.ChainReplay` (signatures, commit QC, order
certificate, hash links, checkpoints against the replayed contract) before it is appended;
entries above the head wait in a bounded buffer until the gap is filled. A refused entry is
counted by reason and its sender is not asked again for `shun_s`. The node's reputations —
what its agent observes — are those of its own replayed contract, so a node that missed
blocks sees older reputations until it catches up.

A Byzantine node (`forge=True`) serves forged entries: one transaction byte flipped, which
every honest node refuses (the Merkle root no longer matches, and a re-rooted header would
break the QC).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from skyfleet.swarm.offload import Send
from skyfleet.trust.blocks import HEADER_BYTES
from skyfleet.trust.entry import LedgerEntry, decode_entry, encode_entry
from skyfleet.trust.genesis import Genesis
from skyfleet.trust.ledger import Head, Ledger, LedgerError
from skyfleet.trust.replay import ChainReplay


@dataclass(frozen=True)
class SyncRequest:
    """`sender` asks `target` for ledger heights `from_height` … `to_height` (SKY_SYNC_REQUEST)."""

    sender: int
    target: int
    from_height: int
    to_height: int


@dataclass(frozen=True)
class BlockOffer:
    """One ledger entry from `sender` (SKY_SYNC_BLOCK, then the entry as SKY_CHUNK frames)."""

    sender: int
    target: int
    height: int
    block_hash: bytes
    object: int
    body: bytes


CANDIDATES = 3
"""Different copies of one height kept while it waits above the head."""

PREV_HASH_AT = 8
"""Offset of the previous block's hash in a block header (after the u64 height)."""


class LedgerReplica:
    """A node's ledger and the sync protocol that fills it (see the module docstring)."""

    def __init__(
        self,
        node: int,
        genesis: Genesis,
        path: str,
        *,
        forge: bool = False,
        batch: int = 8,
        max_ahead: int = 64,
        retry_s: float = 1.0,
        shun_s: float = 30.0,
        resume: bool = False,
    ) -> None:
        """`resume`: continue the ledger file at `path` (it must hold this genesis' chain; its
        blocks are replayed by `restore`); otherwise a new file."""
        self.node = node
        self.ledger = _reopen(path, genesis) if resume else Ledger.create(path, genesis)
        self.replay = ChainReplay(genesis)
        self.forge = forge
        self.batch, self.max_ahead = batch, max_ahead
        self.retry_s, self.shun_s = retry_s, shun_s
        self.peers: dict[int, int] = {}
        """Ledger height each peer last announced."""
        self.ahead: dict[int, list[tuple[LedgerEntry, str]]] = {}
        """Entries above the head, by height: the copies received (with where from)."""
        self.asked: tuple[int, float, int] | None = None
        """(peer, time, last height) of the outstanding request."""
        self.shunned: dict[int, float] = {}
        self.refused: Counter[str] = Counter()
        self.stats: Counter[str] = Counter()
        self._objects = 0
        self.on_append: Callable[[LedgerEntry], None] | None = None
        """Called after each entry is appended (the node's consensus replica listens)."""

    # ------------------------------------------------------------- state

    @property
    def height(self) -> int:
        """Blocks held (the next height)."""
        return self.replay.height

    @property
    def head_hash(self) -> bytes:
        return self.replay.head_hash

    @property
    def head(self) -> Head:
        """Where the ledger ends (its last block's height: `height` − 1), as `ledger verify
        --head` pins it."""
        return Head(self.height - 1, self.head_hash)

    @property
    def score(self) -> np.ndarray:
        """Reputations of this node's own replayed contract."""
        return self.replay.contract.score

    def close(self) -> None:
        self.ledger.close()

    def restore(self) -> int:
        """Replay the blocks the ledger file already holds (a resumed node) through the checks
        a peer's entry gets, without writing them again; `on_append` hears each. Returns how
        many; a block that fails raises `LedgerError` naming its height."""
        held = self.ledger.head_height + 1
        for h in range(self.height, held):
            entry = self.ledger.entry(h)
            _, why = self.replay.add_changes(c for c in entry.changes if c.height == h)
            why = why or self.replay.check(entry.block, entry.block.hash, entry.checkpoint)
            if why:
                raise LedgerError(f"{self.ledger.path}: block {h}: {why}")
            self.stats["restored"] += 1
            if self.on_append is not None:
                self.on_append(entry)
        return held

    # ------------------------------------------------------------- taking entries

    def seed(self, entry: LedgerEntry) -> None:
        """An entry this node's own consensus replica certified."""
        self._offer(entry, source="consensus")

    def _offer(self, entry: LedgerEntry, source: str) -> bool:
        """Append `entry` if it is the next height and passes the replay, or buffer it (up to
        `CANDIDATES` different copies a height: a forger's copy cannot displace an honest
        one)."""
        h = entry.height
        if h < self.height:
            self.stats["duplicate"] += 1
            return True
        if h > self.height:
            if len(self.ahead) < self.max_ahead or h < max(self.ahead):
                copies = self.ahead.setdefault(h, [])
                if len(copies) < CANDIDATES and all(c[0] != entry for c in copies):
                    copies.append((entry, source))
                if len(self.ahead) > self.max_ahead:
                    del self.ahead[max(self.ahead)]
            return True
        if not self._append(entry, source):
            return False
        while self.height in self.ahead:
            copies = self.ahead.pop(self.height)
            if not any(self._append(*c) for c in copies):
                break
        return True

    def _append(self, entry: LedgerEntry, source: str) -> bool:
        new = [c for c in entry.changes if c.height == entry.height]
        at, why = self.replay.add_changes(new)
        why = why or self.replay.check(entry.block, entry.block.hash, entry.checkpoint)
        if why:
            self.refused[why.split(" (")[0]] += 1
            return False
        for ch in new:
            self.ledger.add_membership_change(ch)
        self.ledger.append(entry.block, entry.checkpoint)
        self.stats[f"from_{source}"] += 1
        if self.on_append is not None:
            self.on_append(entry)
        return True

    # ------------------------------------------------------------- the sync protocol

    def heard(self, peer: int, height: int, now_s: float) -> list[Send]:
        """A beacon said `peer` holds `height` blocks."""
        self.peers[peer] = height
        return self.want(now_s)

    def want(self, now_s: float) -> list[Send]:
        """Ask the peer with the longest ledger for what is missing (one request at a time)."""
        if self.asked is not None and now_s - self.asked[1] < self.retry_s:
            return []
        ok = [
            (h, -p)
            for p, h in self.peers.items()
            if h > self.height and self.shunned.get(p, -1e18) <= now_s
        ]
        if not ok:
            self.asked = None
            return []
        _, neg = max(ok)
        peer = -neg
        last = min(self.peers[peer], self.height + self.batch) - 1
        self.asked = (peer, now_s, last)
        self.stats["requests"] += 1
        return [Send(peer, SyncRequest(self.node, peer, self.height, last), now_s)]

    def push(self, entry: LedgerEntry, to: list[int], now_s: float) -> list[Send]:
        """Disseminate an entry this node decided to `to` (unasked, as the fast path's f+1
        members send a committed batch to every non-member)."""
        if entry.height >= self.height and entry.height not in self.ahead:
            return []  # refused or dropped here: nothing to vouch for
        return [self._offer_to(n, entry.height, entry, now_s) for n in to if n != self.node]

    def _offer_to(self, peer: int, h: int, entry: LedgerEntry, now_s: float) -> Send:
        body = encode_entry(entry)
        if self.forge:
            body = _forged(body)
        self._objects += 1
        self.stats["served"] += 1
        return Send(
            peer, BlockOffer(self.node, peer, h, entry.block.hash, self._objects, body), now_s
        )

    def on_request(self, req: SyncRequest, now_s: float) -> list[Send]:
        """Serve up to `batch` of the heights asked for that this node holds."""
        if req.target != self.node or req.sender == self.node:
            return []
        last = min(req.to_height, self.height - 1, req.from_height + self.batch - 1)
        return [
            self._offer_to(req.sender, h, self.ledger.entry(h), now_s)
            for h in range(max(req.from_height, 0), last + 1)
        ]

    def on_block(self, offer: BlockOffer, now_s: float) -> list[Send]:
        """An entry from a peer: decode, check, append (or buffer); then ask for more."""
        try:
            entry = decode_entry(offer.body)
        except ValueError as err:
            self.refused[f"malformed: {str(err).split(' (')[0]}"] += 1
            self.shunned[offer.sender] = now_s + self.shun_s
            return self._retry(now_s)
        if not self._offer(entry, source="peer"):
            self.shunned[offer.sender] = now_s + self.shun_s
            return self._retry(now_s)
        # the sender holds this height: a gap below it can be asked of it at once, without
        # waiting for its next beacon
        self.peers[offer.sender] = max(self.peers.get(offer.sender, 0), entry.height + 1)
        if self.asked is not None and self.height > self.asked[2]:
            self.asked = None  # the request is answered
        return self.want(now_s)

    def _retry(self, now_s: float) -> list[Send]:
        self.asked = None
        return self.want(now_s)


def _reopen(path: str, genesis: Genesis) -> Ledger:
    """The ledger file at `path`, if it is this genesis' chain (else `LedgerError`)."""
    ledger = Ledger.open(path)
    if ledger.genesis.encode() != genesis.encode():
        ledger.close()
        raise LedgerError(f"{path}: the ledger of another chain ({ledger.chain_id.hex()[:16]}…)")
    return ledger


def _forged(body: bytes) -> bytes:
    """The entry with the first transaction's first byte flipped (what a forger serves)."""
    i = HEADER_BYTES
    for _ in range(2):  # skip the commit QC and the order certificate
        i += 2 + 66 * int.from_bytes(body[i : i + 2], "big")
    if int.from_bytes(body[i : i + 2], "big") == 0:  # no transaction: forge the prev hash
        return body[:PREV_HASH_AT] + bytes(32) + body[PREV_HASH_AT + 32 :]
    j = i + 4  # past the count and the first transaction's length
    return body[:j] + bytes([body[j] ^ 0xFF]) + body[j + 1 :]


__all__ = ["BlockOffer", "LedgerReplica", "SyncRequest"]
