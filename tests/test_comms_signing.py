"""MAVLink 2 signing between agents: the gate drops unsigned, wrong-key, replayed, unknown-id,
malformed and out-of-window frames (counted per reason), a forged frame cannot poison a stream
(pymavlink's own check can), the stream table is bounded — sans-IO and over real UDP sockets."""

from __future__ import annotations

import hashlib
import socket
import struct

import pytest

from skyfleet.comms import dialect
from skyfleet.comms.endpoint import UdpEndpoint
from skyfleet.comms.signing import (
    DROP_REASONS,
    FUTURE_S,
    FrameGate,
    FrameSigner,
    link_key,
    link_keys,
    mavlink_timestamp,
)
from skyfleet.trust.identity import Consortium

T0 = 1_800_000_000.0  # a Unix time (2027)
MASTER = hashlib.sha256(b"test master").digest()


class Clock:
    def __init__(self, t: float = T0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


@pytest.fixture(scope="module")
def mod():
    return dialect.load()


def vote(mod, sender: int = 1):
    return mod.MAVLink_sky_pbft_vote_message(1, 7, 0, 2, sender, bytes(range(32)), bytes(64))


def signer(mod, node: int, clock, key: bytes | None = None, link_id: int = 0) -> FrameSigner:
    return FrameSigner(mod, node, key or link_key(MASTER, node), clock, link_id=link_id)


def gate(mod, clock, nodes=(0, 1, 2, 3)) -> FrameGate:
    return FrameGate(mod, link_keys(MASTER, list(nodes)), clock)


def resign(frame: bytes, key: bytes, stamp: int, link_id: int = 0) -> bytes:
    """The frame's signature block redone by hand with `key` and `stamp`."""
    body = frame[:-13] + bytes([link_id]) + stamp.to_bytes(6, "little")
    return body + hashlib.sha256(key + body).digest()[:6]


def only(g: FrameGate) -> dict[str, int]:
    return {k: v for k, v in g.dropped.items() if v}


def test_link_keys_are_per_node_and_per_master() -> None:
    k = link_keys(MASTER, [0, 1])
    assert len(k[0]) == 32 and k[0] != k[1]
    assert link_key(hashlib.sha256(b"other").digest(), 0) != k[0]
    assert mavlink_timestamp(1_420_070_400 + 1.5) == 150_000


def test_consortium_link_keys_follow_the_ca_and_the_epoch() -> None:
    a = Consortium.deterministic_for_tests(4, seed=1)
    b = Consortium.deterministic_for_tests(4, seed=1)
    c = Consortium.deterministic_for_tests(4, seed=2)
    assert sorted(a.link_keys()) == [0, 1, 2, 3]
    assert a.link_keys() == b.link_keys()  # the CA reproduces its table
    assert a.link_keys()[0] != c.link_keys()[0]  # another CA, other keys
    a.bind(b"chain-x")
    assert a.link_keys()[0] != b.link_keys()[0]  # bound to the chain id


def test_genuine_frames_pass_and_decode(mod) -> None:
    clock = Clock()
    g, s = gate(mod, clock), signer(mod, 1, clock)
    msgs = g.feed(s.pack(vote(mod)) + s.pack(vote(mod)))  # two frames in one datagram
    assert [m.get_type() for m in msgs] == ["SKY_PBFT_VOTE"] * 2
    assert msgs[0].sender == 1 and bytes(msgs[0].digest) == bytes(range(32))
    assert g.accepted == 2 and not only(g)


def test_each_bad_frame_is_dropped_for_its_reason(mod) -> None:
    clock = Clock()
    g, s = gate(mod, clock), signer(mod, 1, clock)
    good = s.pack(vote(mod))
    unsigned_mav = mod.MAVLink(None, srcSystem=2, srcComponent=191)
    cases = {
        "unsigned": bytes(vote(mod).pack(unsigned_mav)),
        "bad_signature": signer(mod, 1, clock, key=bytes(32)).pack(vote(mod)),  # wrong key
        "unknown_sender": signer(mod, 9, clock, key=link_key(MASTER, 9)).pack(vote(mod)),
        "mavlink1": bytes([0xFE, 1, 0, 1, 1, 0, 0, 0, 0]),
        "bad_data": good[:20],  # truncated
    }
    for reason, frame in cases.items():
        assert g.feed(frame) == [], reason
        assert g.dropped[reason] == 1, reason
    assert g.accepted == 0
    # unknown message id, signed with the right key and a correct CRC: still dropped
    unknown = bytearray(good)
    unknown[7:10] = (44099).to_bytes(3, "little")
    assert g.feed(resign(bytes(unknown), link_key(MASTER, 1), 10)) == []
    assert g.dropped["unknown_id"] == 1
    # a correct signature over a corrupted CRC: bad data, not accepted
    bad_crc = bytearray(good)
    bad_crc[-15] ^= 0xFF
    stamp = int.from_bytes(good[-12:-6], "little")
    assert g.feed(resign(bytes(bad_crc), link_key(MASTER, 1), stamp)) == []
    assert g.dropped["bad_data"] == 2
    assert set(g.dropped) == set(DROP_REASONS)


def test_replays_are_dropped(mod) -> None:
    clock = Clock()
    g, s = gate(mod, clock), signer(mod, 1, clock)
    a, b = s.pack(vote(mod)), s.pack(vote(mod))
    assert len(g.feed(a)) == 1 and len(g.feed(b)) == 1
    assert g.feed(a) == [] and g.feed(b) == []
    assert g.dropped["replay"] == 2
    # an old capture replayed to a receiver that never saw the stream: outside the window
    late = gate(mod, Clock(T0 + 120.0))
    assert late.feed(a) == [] and late.dropped["replay"] == 1


def test_a_forged_stream_poison_frame_locks_nobody_out(mod) -> None:
    """A frame claiming node 1's stream with a timestamp years ahead and a bad signature:
    pymavlink's check records the timestamp first and then rejects every genuine frame; the
    gate checks the signature first and keeps accepting node 1."""
    clock = Clock()
    s = signer(mod, 1, clock)
    genuine = s.pack(vote(mod))
    far = mavlink_timestamp(T0) + 10**12
    poison = resign(genuine, bytes(32), far)  # attacker lacks the key
    g = gate(mod, clock)
    assert g.feed(poison) == [] and g.dropped["bad_signature"] == 1
    clock.t += 0.1
    assert len(g.feed(s.pack(vote(mod)))) == 1
    # the same two frames against pymavlink's own signing check
    stock = mod.MAVLink(None)
    stock.signing.secret_key = link_key(MASTER, 1)
    with pytest.raises(mod.MAVError, match="Invalid signature"):
        stock.decode(bytearray(poison))
    assert stock.signing.stream_timestamps  # the forged timestamp was recorded …
    with pytest.raises(mod.MAVError, match="Invalid signature"):
        stock.decode(bytearray(s.pack(vote(mod))))  # … and the genuine sender is locked out


def test_a_member_cannot_stamp_far_ahead(mod) -> None:
    clock = Clock()
    g = gate(mod, clock)
    ahead = signer(mod, 1, Clock(T0 + 3600.0)).pack(vote(mod))
    assert g.feed(ahead) == [] and g.dropped["future"] == 1
    assert len(g.feed(signer(mod, 1, clock).pack(vote(mod)))) == 1


def test_a_stamp_more_than_five_seconds_ahead_is_refused(mod) -> None:
    """The window ahead is FUTURE_S (5 s), not the minute a new stream may lag by: a frame
    stamped 10 s ahead would otherwise lock the genuine sender out for 10 s."""
    assert FUTURE_S == 5.0
    clock = Clock()
    g = gate(mod, clock)
    assert g.feed(signer(mod, 1, Clock(T0 + 10.0)).pack(vote(mod))) == []
    assert g.dropped["future"] == 1
    assert len(g.feed(signer(mod, 2, Clock(T0 + 2.0)).pack(vote(mod)))) == 1  # clock error
    assert len(g.feed(signer(mod, 1, clock).pack(vote(mod)))) == 1  # not locked out


def test_the_stream_table_is_bounded(mod) -> None:
    clock = Clock()
    g = FrameGate(mod, link_keys(MASTER, [0, 1]), clock, max_streams=6, streams_per_sender=4)
    for link in range(5):  # node 1 opens 5 streams (link ids); the 5th is refused
        g.feed(signer(mod, 1, clock, link_id=link).pack(vote(mod)))
    assert g.accepted == 4 and g.dropped["streams_full"] == 1
    for link in range(3):  # node 0 still has room, up to the table's bound of 6
        g.feed(signer(mod, 0, clock, link_id=link).pack(vote(mod, sender=0)))
    assert g.accepted == 6 and g.dropped["streams_full"] == 2
    assert len(g.streams) == 6


def test_a_new_epoch_drops_a_removed_member(mod) -> None:
    clock = Clock()
    g, s = gate(mod, clock), signer(mod, 3, clock)
    assert len(g.feed(s.pack(vote(mod, 3)))) == 1
    g.set_keys(link_keys(MASTER, [0, 1, 2]))
    assert g.feed(s.pack(vote(mod, 3))) == [] and g.dropped["unknown_sender"] == 1
    assert all(k[1] != 4 for k in g.streams)


def test_over_udp_only_genuine_frames_reach_the_agent(mod) -> None:
    """Two endpoints on real sockets and an attacker's raw socket injecting each kind of bad
    frame: the receiving agent gets exactly the genuine messages, and counts the rest."""
    clock = Clock()
    rx = UdpEndpoint(signer(mod, 0, clock), gate(mod, clock))
    tx = UdpEndpoint(signer(mod, 1, clock), gate(mod, clock))
    evil = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        first = tx.send(vote(mod), rx.address)
        bad = [
            bytes(vote(mod).pack(mod.MAVLink(None, srcSystem=2, srcComponent=191))),  # unsigned
            signer(mod, 1, clock, key=bytes(32)).pack(vote(mod)),  # wrong key
            first,  # replay
            resign(
                bytes(first[:7]) + (44099).to_bytes(3, "little") + first[10:],
                link_key(MASTER, 1),
                99,
            ),
            resign(first, bytes(32), mavlink_timestamp(T0) + 10**12),  # stream poison
        ]
        for frame in bad:
            evil.sendto(frame, rx.address)
        clock.t += 0.05
        tx.send(vote(mod), rx.address)
        got = []
        for _ in range(50):
            got += rx.receive(timeout_s=0.05)
            if len(got) >= 2 and sum(rx.gate.dropped.values()) >= len(bad):
                break
        assert [m.get_type() for m, _ in got] == ["SKY_PBFT_VOTE"] * 2
        assert all(addr == tx.address for _, addr in got)
        d = rx.gate.dropped
        assert d["unsigned"] == 1 and d["replay"] == 1 and d["unknown_id"] == 1
        assert d["bad_signature"] == 2
    finally:
        rx.close()
        tx.close()
        evil.close()


def test_mavlink_v1_heartbeat_struct_is_dropped_not_parsed(mod) -> None:
    """A MAVLink 1 frame (magic 0xFE) from anyone: the agents speak signed MAVLink 2 only."""
    clock = Clock()
    g = gate(mod, clock)
    v1 = struct.pack("<BBBBBB", 0xFE, 9, 0, 1, 1, 0) + bytes(9) + b"\x00\x00"
    assert g.feed(v1 + signer(mod, 1, clock).pack(vote(mod))) != []  # framing continues after it
    assert g.dropped["mavlink1"] == 1
