"""`World.draw` gives the fast path's env's world: same hardware, devices, start positions,
adversaries and task stream for the same scenario and seed."""

from __future__ import annotations

import numpy as np
import pytest

from skyfleet.config import load_scenario
from skyfleet.lacnet.env import LacnetEnv
from skyfleet.lacnet.tasks import TaskGenerators
from skyfleet.lacnet.world import World


@pytest.mark.parametrize("name,seed", [("baseline", 1), ("high_threat", 7)])
def test_world_is_the_envs(name: str, seed: int) -> None:
    sc = load_scenario(name, ['trust.engine="closed_form"'])
    env = LacnetEnv(sc, seed=seed)
    env.reset_arrays(seed)
    w = World.draw(sc, seed)
    np.testing.assert_array_equal(w.hardware.cpu_max_hz, env.cpu_max_hz)
    np.testing.assert_array_equal(w.hardware.dev_pos_enu_m, env.dev_pos)
    np.testing.assert_array_equal(w.hardware.dev_rate, env.dev_rate)
    np.testing.assert_array_equal(w.pos_enu_m, env.fleet.pos_enu_m)
    np.testing.assert_array_equal(w.adversaries.role, env.adv.role)
    assert w.adversaries.malicious.sum() == sc.n_byzantine + sc.n_selfish
    first = TaskGenerators(sc.tasks, w.hardware.dev_rate, w.streams.tasks).emit()
    np.testing.assert_array_equal(first.device, env.arrivals.tasks.device)
    np.testing.assert_array_equal(first.cycles, env.arrivals.tasks.cycles)
