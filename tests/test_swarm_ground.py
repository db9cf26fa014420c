"""The SIL ground devices: the fast path's task stream, association to the aircraft with the
best mean A2G link, and upload times from the A2G model."""

from __future__ import annotations

import numpy as np
import pytest

from skyfleet.comms import channel
from skyfleet.config import load_scenario
from skyfleet.lacnet.tasks import TaskGenerators
from skyfleet.swarm.ground import GroundDevices


def setup(seed: int = 3):
    sc = load_scenario("baseline", ["n_uav=2", "tasks.n_devices=2", "trust.enabled=false"])
    dev = np.array([[100.0, 100.0, 0.0], [1900.0, 1900.0, 0.0]])
    rate = np.array([2.0, 3.0])
    pos = np.array([[120.0, 90.0, 80.0], [1850.0, 1950.0, 80.0]])  # one above each device
    g = GroundDevices(sc, dev, rate, np.random.default_rng(seed), np.random.default_rng(99))
    return sc, dev, rate, pos, g


def test_tasks_are_the_fast_paths_stream_and_go_to_the_nearest_aircraft() -> None:
    sc, dev, rate, pos, g = setup()
    ref = TaskGenerators(sc.tasks, rate, np.random.default_rng(3))
    for k in range(20):
        ups = g.slot(k, pos)
        batch = ref.emit()
        assert len(ups) == len(batch)
        assert [u.device for u in ups] == batch.device.tolist()
        assert [u.task.cycles for u in ups] == pytest.approx(batch.cycles.tolist())
        for u in ups:
            assert u.task.requester == u.device  # device 0 under aircraft 0, 1 under 1
            assert u.task.slot_start_s == k * sc.sim.slot_s
            assert u.task.deadline_s > u.task.slot_start_s
            assert u.arrive_s > u.task.slot_start_s
    # task ids count up per aircraft
    ids = [u.task.task for u in g.slot(20, pos) + g.slot(21, pos) if u.task.requester == 0]
    assert ids == sorted(ids) and len(set(ids)) == len(ids)


def test_upload_time_is_bits_over_the_a2g_shannon_rate() -> None:
    """Against the channel model's own building blocks, drawn with the same generator."""
    sc, dev, rate, pos, g = setup()
    ups = []
    while not ups:
        ups = g.slot(0, pos)
    rng = np.random.default_rng(99)
    active = sorted({u.device for u in ups})
    link = channel.A2GChannel(sc.comms).sample_pairs(pos[active], dev[active], rng)
    noise = channel.noise_power_w(sc.comms.noise_dbm_per_hz, sc.comms.bandwidth_hz)
    for u in ups:
        gain = link.gain_lin[active.index(u.device)]
        r = sc.comms.bandwidth_hz * np.log2(1 + sc.comms.p_device_w * gain / noise)
        assert u.arrive_s - u.task.slot_start_s == pytest.approx(u.task.data_bits / r, rel=1e-9)
