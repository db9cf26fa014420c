"""Typed agent messages survive the dialect: encode → signed frame → gate → decode."""

from __future__ import annotations

import pytest

from skyfleet.comms import dialect
from skyfleet.comms.signing import FrameGate, FrameSigner, link_keys
from skyfleet.swarm.offload import Accept, Decline, Request, Result, Task, result_hash
from skyfleet.swarm.wire import Beacon, TaskUpload, decode, encode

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
