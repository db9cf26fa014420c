"""Large objects as SKY_CHUNK fragments: sizes by hand, reassembly in any order and over real
signed frames, and a buffer that stays bounded under a flood of unfinished objects."""

from __future__ import annotations

import hashlib

import pytest

from skyfleet.comms import dialect
from skyfleet.comms.chunks import CHUNK_BYTES, Reassembler, fragment
from skyfleet.comms.signing import FrameGate, FrameSigner, link_keys

BATCH = 1


@pytest.fixture(scope="module")
def mod():
    return dialect.load()


def blob(n: int) -> bytes:
    out = b""
    while len(out) < n:
        out += hashlib.sha256(len(out).to_bytes(4, "big")).digest()
    return out[:n]


def test_fragment_sizes_by_hand(mod) -> None:
    assert CHUNK_BYTES == 232
    parts = fragment(mod, 3, 11, BATCH, blob(1000))  # 1000 = 4·232 + 72
    assert [p.len for p in parts] == [232, 232, 232, 232, 72]
    assert {p.count for p in parts} == {5} and {p.total_len for p in parts} == {1000}
    assert len(fragment(mod, 3, 12, BATCH, b"")) == 1
    assert len(fragment(mod, 3, 13, BATCH, blob(232))) == 1


def test_reassembly_in_any_order_with_duplicates(mod) -> None:
    data = blob(1000) + bytes(300)  # trailing zeros survive MAVLink's zero truncation
    parts = fragment(mod, 3, 11, BATCH, data)
    r = Reassembler()
    assert len(parts) == 6  # 1300 = 5·232 + 140
    order = [5, 0, 2, 2, 1, 4, 3]
    got = [r.add(parts[i], 0.0) for i in order]
    assert got[:-1] == [None] * 6
    assert got[-1] == (3, 11, BATCH, data)
    assert r.buffered_bytes == 0 and r.completed == 1


def test_over_signed_frames(mod) -> None:
    """Fragments packed as signed MAVLink 2 frames, gated, decoded and reassembled."""
    keys = link_keys(b"m" * 32, [0, 1])
    s = FrameSigner(mod, 1, keys[1], lambda: 1.8e9)
    g = FrameGate(mod, keys, lambda: 1.8e9)
    data = blob(5000)
    r = Reassembler()
    out = None
    for p in fragment(mod, 1, 99, BATCH, data):
        (m,) = g.feed(s.pack(p))
        out = r.add(m, 0.0) or out
    assert out == (1, 99, BATCH, data)


def test_inconsistent_and_oversized_fragments_are_dropped(mod) -> None:
    r = Reassembler(max_object_bytes=2000)
    assert r.add(fragment(mod, 1, 1, BATCH, blob(3000))[0], 0.0) is None
    assert r.dropped["too_big"] == 1
    a = fragment(mod, 1, 2, BATCH, blob(500))
    b = fragment(mod, 1, 2, BATCH, blob(700))  # same object id, other length
    r.add(a[0], 0.0)
    r.add(b[1], 0.0)
    assert r.dropped["inconsistent"] == 1
    lie = fragment(mod, 1, 3, BATCH, blob(500))[0]
    lie.count = 9  # 500 bytes cannot take 9 fragments
    assert r.add(lie, 0.0) is None and r.dropped["inconsistent"] == 2


def test_a_flood_of_unfinished_objects_stays_bounded(mod) -> None:
    r = Reassembler(max_objects=8, max_bytes=8 * CHUNK_BYTES)
    for obj in range(1000):  # first fragment of 1000 two-fragment objects, none finished
        r.add(fragment(mod, 2, obj, BATCH, blob(400))[0], 0.0)
    assert r.buffered_bytes <= 8 * CHUNK_BYTES
    assert r.dropped["evicted"] == 992
    # the newest ones are still there and finish
    last = fragment(mod, 2, 999, BATCH, blob(400))
    assert r.add(last[1], 0.0) == (2, 999, BATCH, blob(400))


def test_partial_objects_expire(mod) -> None:
    r = Reassembler(timeout_s=5.0)
    parts = fragment(mod, 1, 5, BATCH, blob(600))
    r.add(parts[0], 0.0)
    assert r.add(parts[1], 6.0) is None  # the first fragment expired at 5 s
    assert r.dropped["expired"] == 1
