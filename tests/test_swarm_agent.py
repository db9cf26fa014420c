"""A SIL agent fed the fast path's situation — the same beacons, uploads, queue and reputations
— observes the same vector with the same function, and picks the same neighbours."""

from __future__ import annotations

import numpy as np
import pytest

from skyfleet.brain.schemes import make_scheme
from skyfleet.config import load_scenario
from skyfleet.lacnet.env import LacnetEnv
from skyfleet.swarm.agent import Agent, NodeSpec
from skyfleet.swarm.offload import Behaviour, Request, Send, Task
from skyfleet.swarm.wire import Beacon, TaskUpload

# K_A2A = 60 dB: the env's fading draw is its mean gain to ~0.1 %, the agent's prediction
SETS = ['trust.engine="closed_form"', "comms.k_a2a_db=60.0"]


@pytest.fixture(scope="module")
def env():
    e = LacnetEnv(load_scenario("baseline", SETS), seed=4)
    e.reset_arrays(4)
    scheme = make_scheme("greedy")
    scheme.reset(e, 4)
    for _ in range(6):  # queues, allocations and reputations away from their start values
        e.step_arrays(*scheme.act(e.observations, e.action_mask))
    return e


def agent_in(env: LacnetEnv, i: int, behaviour: Behaviour | None = None) -> Agent:
    sc, n, t0 = env.scenario, env.n, env.slot * env.dt
    pos, vel = env.fleet.pos_enu_m, env.fleet.vel_enu_mps
    spec = NodeSpec(i, float(env.cpu_max_hz[i]), behaviour or Behaviour())
    a = Agent(spec, sc, tuple(range(n)), lambda: env.chain.score)
    a.start_slot(env.slot, t0, pos[i], vel[i])
    a.offload.busy_until_s = float(env.busy_until[i])
    a.offload.f_alloc_hz = float(env.f_alloc[i])
    for j in range(n):
        b = Beacon(j, t0, tuple(pos[j]), tuple(vel[j]), max(env.busy_until[j] - t0, 0.0),
                   float(env.cpu_max_hz[j]), float(env.f_alloc[j]))  # fmt: skip
        a.on_message(b, t0)
    batch = env.arrivals.tasks
    for k in np.flatnonzero(env.arrivals.home == i):
        t = Task(int(k), i, float(batch.data_bits[k]), float(batch.cycles[k]), t0,
                 t0 + float(batch.deadline_s[k]))  # fmt: skip
        a.on_message(TaskUpload(t, int(batch.device[k])), t0 + float(env.arrivals.upload_s[k]))
    return a


def test_the_agent_observes_what_the_env_observes(env) -> None:
    t0 = env.slot * env.dt
    lay = env.layout
    rate = lay.nbr_index("rate")
    for i in range(env.n):
        view = agent_in(env, i).observe(t0, env.fleet.pos_enu_m[i], env.fleet.vel_enu_mps[i])
        want = env.observations[i]
        assert view.neighbours == tuple(int(x) for x in env.neighbor_ids[i] if x >= 0)
        np.testing.assert_array_equal(view.mask, env.action_mask[i])
        other = np.setdiff1d(np.arange(lay.dim), rate)
        np.testing.assert_allclose(view.obs[other], want[other], rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(view.obs[rate], want[rate], rtol=2e-3)


def test_stale_and_out_of_range_beacons_are_not_neighbours(env) -> None:
    """The two nearest neighbours leave their slots — one beacons from far away, the other's
    last beacon is a slot old — and the next nearest move up in their place."""
    t0 = env.slot * env.dt
    pos0, vel0 = env.fleet.pos_enu_m[0], env.fleet.vel_enu_mps[0]
    before = agent_in(env, 0).observe(t0, pos0, vel0).neighbours
    assert len(before) >= 3
    near, stale = before[0], before[1]
    a = agent_in(env, 0)
    a.on_message(Beacon(near, t0, (1e5, 1e5, 80.0), (0.0, 0.0, 0.0), 0.0, 1e9, 1e9), t0)
    a.beacons[stale] = Beacon(stale, t0 - env.dt, tuple(env.fleet.pos_enu_m[stale]),
                              (0.0, 0.0, 0.0), 0.0, 1e9, 1e9)  # fmt: skip
    after = a.observe(t0, pos0, vel0).neighbours
    assert near not in after and stale not in after
    assert after[: len(before) - 2] == before[2:]


def test_a_dos_attacker_floods_its_most_reputable_neighbour(env) -> None:
    """Poisson(λ) fake requests a slot, drawn like real tasks, all at the neighbour with the
    highest reputation; never while the on-off schedule is off."""
    t0 = env.slot * env.dt
    counts = []
    for trial in range(40):
        a = agent_in(env, 0, Behaviour(dos_per_slot=6.0))
        a.offload.rng = np.random.default_rng(trial)
        a.observe(t0, env.fleet.pos_enu_m[0], env.fleet.vel_enu_mps[0])
        outs = a.act(0, np.zeros(4), t0)
        fakes = [o for o in outs if isinstance(o, Send) and isinstance(o.msg, Request)]
        rep = env.chain.score
        best = max(a.view.neighbours, key=lambda j: (rep[j], -j))
        assert {o.to for o in fakes} <= {best}
        assert all(o.msg.task.requester == 0 and o.msg.provider == best for o in fakes)
        counts.append(len(fakes))
    assert abs(np.mean(counts) - 6.0) < 4 * np.sqrt(6.0 / 40)  # ± 4 σ of the mean
    quiet = agent_in(env, 0, Behaviour(dos_per_slot=6.0, attacking=lambda t: False))
    quiet.observe(t0, env.fleet.pos_enu_m[0], env.fleet.vel_enu_mps[0])
    assert not [o for o in quiet.act(0, np.zeros(4), t0) if isinstance(o, Send)]
