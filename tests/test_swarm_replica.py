"""Each node's own ledger in the SIL swarm: the wire form of a ledger height, the replay that
`ledger verify` and a syncing replica share, and the pull protocol between replicas — with a
forger among them — against a chain the real SS-PBFT layer committed."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from trust_helpers import offload

from skyfleet.comms import dialect
from skyfleet.comms.chunks import CHUNK_BYTES
from skyfleet.config import TrustConfig
from skyfleet.swarm.offload import Send
from skyfleet.swarm.replica import BlockOffer, LedgerReplica, SyncRequest
from skyfleet.swarm.wire import Inbox, frames
from skyfleet.trust.chain import TrustLayer
from skyfleet.trust.entry import decode_entry, encode_entry
from skyfleet.trust.ledger import Ledger
from skyfleet.trust.replay import ChainReplay

N, BLOCKS = 8, 23  # checkpoints at heights 9 and 19 (K = 10)


@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    path = tmp_path_factory.mktemp("chain") / "chain.db"
    layer = TrustLayer(N, TrustConfig(), seed=5, ledger_path=str(path))
    rng = np.random.default_rng(0)
    pos = np.c_[rng.uniform(0, 300, (N, 2)), rng.uniform(50, 100, N)]
    task = 0
    for r in range(BLOCKS):
        for req in range(N):
            task += 1
            offload(layer, r, req, (req + 1) % N, task, ok=req != 3)
        layer.step(2.0 * r, pos)
    led = layer.ledger
    assert led.head_height + 1 >= 20  # one shard of 8: one block per interval
    return led, layer


def _entries(led: Ledger):
    return [led.entry(h) for h in range(led.head_height + 1)]


def test_an_entry_round_trips_byte_for_byte_and_nothing_else_decodes(chain) -> None:
    led, _ = chain
    for e in _entries(led):
        raw = encode_entry(e)
        back = decode_entry(raw)
        assert back == e and encode_entry(back) == raw
        assert (e.checkpoint is not None) == (e.height % 10 == 9)
    raw = encode_entry(led.entry(9))
    for bad in (raw[:-1], raw + b"\x00", raw[:100]):
        with pytest.raises(ValueError):
            decode_entry(bad)


def test_replay_accepts_the_chain_and_leaves_the_layers_reputations(chain) -> None:
    led, layer = chain
    replay = ChainReplay(led.genesis)
    for e in _entries(led):
        assert replay.check(e.block, e.block.hash, e.checkpoint) is None
    assert replay.height == led.head_height + 1 and replay.head_hash == led.head_hash
    assert replay.confirmed == 19
    # the reputations a node observes are the chain's own: same contract, same blocks
    np.testing.assert_array_equal(replay.contract.score, layer.reputation)


def test_a_refused_entry_changes_nothing(chain) -> None:
    led, _ = chain
    entries = _entries(led)
    replay = ChainReplay(led.genesis)
    for e in entries[:9]:
        assert replay.check(e.block, e.block.hash, e.checkpoint) is None
    nine = entries[9]
    digest = replay.contract.state_digest()
    cp = nine.checkpoint
    assert cp is not None
    cases = {
        "checkpoint missing": None,
        "checkpoint is unsigned": dataclasses.replace(cp, sigs=()),
        "checkpoint state digest": dataclasses.replace(cp, state_digest=bytes(32)),
        # quorum ⌈(n + f + 1)/2⌉ at n = 8, f = 2: 6
        "checkpoint has 1 signatures, quorum is 6 of 8": dataclasses.replace(cp, sigs=cp.sigs[:1]),
    }
    for why, bad in cases.items():
        refused = replay.check(nine.block, nine.block.hash, bad)
        assert refused is not None and refused.startswith(why), refused
        assert replay.height == 9 and replay.contract.state_digest() == digest
    assert replay.check(entries[10].block, entries[10].block.hash, None) == "header says height 10"
    assert replay.check(nine.block, nine.block.hash, cp) is None


def _replica(tmp_path, node, led, **kw) -> LedgerReplica:
    return LedgerReplica(node, led.genesis, str(tmp_path / f"node-{node}.db"), **kw)


def _exchange(replicas: dict[int, LedgerReplica], sends: list[Send], now: float) -> int:
    """Deliver sends (and their answers) until quiet; returns how many were delivered."""
    count = 0
    while sends:
        s = sends.pop(0)
        count += 1
        r = replicas[s.to]
        if isinstance(s.msg, SyncRequest):
            sends += r.on_request(s.msg, now)
        elif isinstance(s.msg, BlockOffer):
            sends += r.on_block(s.msg, now)
    return count


def test_a_node_catches_up_from_a_peer_in_batches_and_refuses_a_forger(chain, tmp_path) -> None:
    led, _ = chain
    entries = _entries(led)
    n_blocks = len(entries)
    full = _replica(tmp_path, 0, led)
    forger = _replica(tmp_path, 1, led, forge=True)
    late = _replica(tmp_path, 2, led, batch=8)
    for e in entries:
        full.seed(e)
        forger.seed(e)
    reps = {0: full, 1: forger, 2: late}
    # the forger's beacon comes first and claims the same height: the node asks it first
    first = late.heard(1, forger.height, 0.0)
    assert [type(s.msg) for s in first] == [SyncRequest] and first[0].to == 1
    assert (first[0].msg.from_height, first[0].msg.to_height) == (0, 7)
    _exchange(reps, first, 0.0)
    assert late.height == 0 and sum(late.refused.values()) >= 1 and 1 in late.shunned
    # the honest peer then serves it, 8 heights per request: ceil(n / 8) requests
    sends = late.heard(0, full.height, 0.5)
    assert sends and sends[0].to == 0
    _exchange(reps, sends, 0.5)
    assert late.height == n_blocks and late.head_hash == full.head_hash
    assert late.stats["requests"] == 1 + -(-n_blocks // 8)
    assert late.stats["from_peer"] == n_blocks
    late.close()
    check = Ledger.open(str(tmp_path / "node-2.db"))
    assert check.verify().ok and check.head_hash == led.head_hash


def test_entries_above_the_head_wait_until_the_gap_is_filled(chain, tmp_path) -> None:
    led, _ = chain
    entries = _entries(led)
    r = _replica(tmp_path, 3, led)
    for e in reversed(entries[:12]):
        r.seed(e)
    assert r.height == 12 and not r.ahead and r.stats["from_consensus"] == 12


def test_block_offers_cross_the_dialect_in_chunks_and_reassemble(chain) -> None:
    led, _ = chain
    mod = dialect.load()
    body = encode_entry(led.entry(9))
    offer = BlockOffer(4, 6, 9, led.block(9).hash, 77, body)
    msgs = frames(mod, offer)
    assert len(msgs) == 1 + -(-len(body) // CHUNK_BYTES)
    sender = mod.MAVLink(None, srcSystem=5, srcComponent=1)
    parser = mod.MAVLink(None)
    inbox = Inbox(6)
    got = []
    for m in reversed(msgs):  # any order
        frame = m.pack(sender)
        for x in parser.parse_buffer(frame) or []:
            out = inbox.take(x, 0.0)
            if out is not None:
                got.append(out)
    assert len(got) == 1
    assert got[0].body == body and got[0].sender == 4
    assert decode_entry(got[0].body) == led.entry(9)


def test_pushed_entries_wait_above_the_head_and_a_forged_copy_displaces_no_honest_one(
    chain, tmp_path
) -> None:
    led, _ = chain
    entries = _entries(led)
    honest = _replica(tmp_path, 4, led)
    forger = _replica(tmp_path, 5, led, forge=True)
    for e in entries[:6]:
        honest.seed(e)
        forger.seed(e)
    r = _replica(tmp_path, 6, led)
    reps = {4: honest, 5: forger, 6: r}
    # the built-in forger's copies do not even decode (Merkle root): refused, sender shunned
    _exchange(reps, [s for e in entries[1:6] for s in forger.push(e, [6], 0.0)], 0.0)
    assert not r.ahead and 5 in r.shunned
    assert r.refused["malformed: Merkle root does not match the transactions"] == 5

    # a subtler forgery decodes (a QC signature altered) and waits beside the honest copy
    def bad_qc(e):
        (nid, sig), *rest = e.block.qc
        block = dataclasses.replace(e.block, qc=((nid, bytes(64)), *rest))
        return BlockOffer(
            9,
            6,
            e.height,
            block.hash,
            1000 + e.height,
            encode_entry(dataclasses.replace(e, block=block)),
        )

    for e in entries[1:6]:
        r.on_block(bad_qc(e), 0.0)
    _exchange(reps, [s for e in entries[1:6] for s in honest.push(e, [6], 0.0)], 0.0)
    assert sorted(r.ahead) == [1, 2, 3, 4, 5]
    assert all(len(c) == 2 for c in r.ahead.values())  # the forged copy came first
    _exchange(reps, honest.push(entries[0], [6], 0.0), 0.0)
    assert r.height == 6 and r.head_hash == entries[5].block.hash and not r.ahead
    assert sum(v for k, v in r.refused.items() if "signature" in k) == 5
    # a node pushes nothing it could not append or hold itself
    empty = _replica(tmp_path, 7, led)
    assert empty.push(entries[3], [6], 0.0) == []
