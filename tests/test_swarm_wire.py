"""Typed agent messages survive the dialect: encode → signed frame → gate → decode."""

from __future__ import annotations

import pytest

from skyfleet.comms import dialect
from skyfleet.comms.signing import FrameGate, FrameSigner, link_keys
from skyfleet.swarm.offload import Accept, Decline, Request, Result, Task, result_hash
from skyfleet.swarm.wire import REFUSALS, Beacon, Inbox, TaskUpload, decode, encode

TASK = Task(7, requester=2, data_bits=1.5e6, cycles=1.2e9, slot_start_s=12.5, deadline_s=14.25)
MESSAGES = [
    Request(TASK, provider=4),
    Accept(7, 2, 4, finish_s=13.125),
    Decline(7, 2, 4, reason=1),
    Result(7, 2, 4, result_hash(2, 7), t_compute_s=0.625),
    Beacon(3, 12.5, (100.0, 200.0, 80.0), (1.0, -2.0, 0.0), 0.75, 1.5e9, 1.25e9, 2, 1, 40),
    TaskUpload(TASK, device=11),
]


@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: type(m).__name__)
def test_round_trip_over_signed_frames(msg) -> None:
    mod = dialect.load()
    keys = link_keys(b"w" * 32, [2])
    frame = FrameSigner(mod, 2, keys[2], lambda: 1.8e9).pack(encode(mod, msg))
    (back,) = FrameGate(mod, keys, lambda: 1.8e9).feed(frame)
    assert decode(back) == msg


def test_a_result_hash_ending_in_zero_bytes_survives() -> None:
    mod = dialect.load()
    msg = Result(1, 0, 1, bytes(30) + b"\x01\x00")
    assert (
        decode(mod.MAVLink(None).decode(bytearray(encode(mod, msg).pack(mod.MAVLink(None))))) == msg
    )


def _through_gate(mod, sender: int, msg, keys):
    frame = FrameSigner(mod, sender, keys[sender], lambda: 1.8e9).pack(encode(mod, msg))
    (back,) = FrameGate(mod, keys, lambda: 1.8e9).feed(frame)
    return back


@pytest.mark.parametrize(
    ("signer", "msg", "receiver", "why"),
    [
        (4, Result(7, 2, 4, result_hash(2, 7)), 2, None),  # the provider, to its requester
        (3, Result(7, 2, 4, result_hash(2, 7)), 2, "wrong_sender"),  # node 3 as provider 4
        (4, Result(7, 2, 4, result_hash(2, 7)), 5, "misaddressed"),  # not 5's task
        (2, Request(TASK, provider=4), 4, None),
        (3, Request(TASK, provider=4), 4, "wrong_sender"),  # node 3 as requester 2
        (253, TaskUpload(TASK, device=11), 2, None),  # the ground gateway
        (3, TaskUpload(TASK, device=11), 2, "wrong_sender"),  # a member as the gateway
        (253, TaskUpload(TASK, device=11), 3, "misaddressed"),  # another aircraft's task
        (1, Beacon(3, 12.5, (1.0, 2.0, 8.0), (0.0, 0.0, 0.0), 0.0, 1e9, 1e9), 0, "wrong_sender"),
        (4, Accept(7, 2, 4, finish_s=13.0), 2, None),
        (2, Decline(7, 2, 4, reason=1), 2, "wrong_sender"),  # the requester as its provider
    ],
)
def test_a_member_cannot_send_under_another_members_name(signer, msg, receiver, why) -> None:
    """Every member holds the link-key table, so the gate cannot tell members apart; the inbox
    takes a message only from the node its sender field names (the ground gateway for a
    task) and only if it is meant for the receiver."""
    mod = dialect.load()
    keys = link_keys(b"w" * 32, [1, 2, 3, 4, 253])
    inbox = Inbox(receiver)
    got = inbox.take(_through_gate(mod, signer, msg, keys), 12.6)
    if why is None:
        assert got == msg and not any(inbox.refused.values())
    else:
        assert got is None and inbox.refused == {**dict.fromkeys(REFUSALS, 0), why: 1}
