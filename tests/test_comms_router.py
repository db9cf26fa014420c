"""The medium: delivery time and loss from the A2A model by hand, range partitions, and the
router forwarding signed frames between real UDP endpoints on a simulated clock."""

from __future__ import annotations

import dataclasses
import math
import socket
import time

import numpy as np
import pytest

from skyfleet.comms import dialect
from skyfleet.comms.endpoint import UdpEndpoint
from skyfleet.comms.medium import SPEED_OF_LIGHT_MPS, Medium
from skyfleet.comms.router import Router
from skyfleet.comms.signing import FrameGate, FrameSigner, link_keys
from skyfleet.config import CommsConfig
from skyfleet.trust.sharding import components

# K = 60 dB: the Rician power gain varies by ~0.1 % (√(2/K)), so the rate follows the mean
# loss to ~3e-4 — tolerances below are 2e-3
COMMS = dataclasses.replace(CommsConfig(), k_a2a_db=60.0)
POS = np.array([[0.0, 0.0, 80.0], [300.0, 400.0, 80.0], [5000.0, 0.0, 80.0]])


def hand_rate_bps(d_m: float) -> float:
    """Shannon rate at P_max over free-space loss + η_LoS (Eq. 4 for LoS), by hand."""
    c = COMMS
    pl_db = 20 * math.log10(4 * math.pi * c.carrier_hz * d_m / SPEED_OF_LIGHT_MPS) + c.eta_los_db
    noise_w = 10 ** ((c.noise_dbm_per_hz - 30) / 10) * c.bandwidth_hz
    snr = c.p_tx_max_w * 10 ** (-pl_db / 10) / noise_w
    return c.bandwidth_hz * math.log2(1 + snr)


def medium(r_min_bps: float = 1e6) -> Medium:
    m = Medium(COMMS, r_min_bps, np.random.default_rng(0))
    m.update(POS)
    return m


def test_delivery_time_by_hand() -> None:
    m = medium()
    at = m.transmit(0, 1, 250, now_s=10.0)
    airtime = 8 * 250 / hand_rate_bps(500.0)
    prop = 500.0 / SPEED_OF_LIGHT_MPS
    assert at - 10.0 - prop == pytest.approx(airtime, rel=2e-3)
    # the sender's radio is busy: a second frame queues behind the first
    at2 = m.transmit(0, 1, 250, now_s=10.0)
    assert at2 - at == pytest.approx(airtime, rel=2e-3)
    assert m.stats.attempts == 2
    assert m.stats.energy_j[0] == pytest.approx(2 * COMMS.p_tx_max_w * airtime, rel=2e-3)


def test_out_of_range_is_lost_and_partitions_follow_geometry() -> None:
    m = medium()
    assert m.transmit(0, 2, 100, 0.0) is None and m.stats.lost["range"] == 1
    # who can reach whom is the trust layer's connectivity: components [0, 1] and [2]
    links = {(a, b) for a in range(3) for b in range(3) if m.reachable(a, b)}
    assert links == {(0, 1), (1, 0)}
    assert components(POS, [0, 1, 2], m.range_m) == ((0, 1), (2,))


def test_outage_against_r_min() -> None:
    """R_min above the link's rate: every attempt fails (P_out capped at 0.999) → lost after
    max_attempts, each attempt charged."""
    m = medium(r_min_bps=10 * hand_rate_bps(500.0))
    lost = sum(m.transmit(0, 1, 100, 0.0) is None for _ in range(20))
    assert lost >= 19 and m.stats.lost["outage"] == lost
    assert m.stats.attempts >= 19 * m.max_attempts


class SimClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def rig():
    mod = dialect.load()
    keys = link_keys(b"k" * 32, [0, 1, 2])
    wall = time.time
    eps = {
        n: UdpEndpoint(FrameSigner(mod, n, keys[n], wall), FrameGate(mod, keys, wall)) for n in keys
    }
    clock = SimClock()
    router = Router(medium(), {n: e.address for n, e in eps.items()}, clock, positions=lambda: POS)
    yield mod, eps, router, clock
    for e in eps.values():
        e.close()
    router.close()


def _drain(router: Router, ep: UdpEndpoint, rounds: int = 20) -> list:
    got = []
    for _ in range(rounds):
        router.poll(0.01)
        router.flush()
        got += ep.receive(0.01)
    return got


def test_router_forwards_at_the_medium_time(rig) -> None:
    mod, eps, router, clock = rig
    vote = mod.MAVLink_sky_pbft_vote_message(1, 0, 0, 0, 0, bytes(32), bytes(64))
    eps[0].send(vote, router.port_for(1))
    eps[0].send(vote, router.port_for(2))  # 5 km away: out of range
    for _ in range(20):
        if router.poll(0.01):
            break
    assert router.flush() is not None  # queued, not yet due at t = 0
    assert eps[1].receive(0.05) == []
    clock.t = 1.0
    got = _drain(router, eps[1])
    assert [m.get_type() for m, _ in got] == ["SKY_PBFT_VOTE"]
    assert _drain(router, eps[2], rounds=3) == []
    assert router.dropped["range"] == 1 and router.forwarded == 1


def test_router_drops_datagrams_from_unregistered_addresses(rig) -> None:
    mod, eps, router, clock = rig
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        raw.sendto(b"\xfd" + bytes(20), router.port_for(1))
        for _ in range(20):
            if router.poll(0.01):
                break
        assert router.dropped["unknown_endpoint"] == 1 and router.flush() is None
    finally:
        raw.close()


def test_injected_frames_arrive_at_their_time(rig) -> None:
    mod, eps, router, clock = rig
    keys = link_keys(b"k" * 32, [0, 1, 2])
    frame = FrameSigner(mod, 2, keys[2], time.time).pack(
        mod.MAVLink_sky_pbft_checkpoint_message(3, 2, bytes(32), bytes(64))
    )
    router.inject(1, frame, at_s=0.5)
    router.flush()
    assert eps[1].receive(0.05) == []
    clock.t = 0.5
    assert [m.get_type() for m, _ in _drain(router, eps[1], 3)] == ["SKY_PBFT_CHECKPOINT"]
