"""Orbit guidance: the velocity command an (orbit speed, radius) action gives, checked by hand,
and a fleet flying orbits in the fast path: every aircraft stays on its station's circle, at
the commanded speed, for the propulsion power of that speed (Zeng et al.'s P(v))."""

import numpy as np
import pytest

from skyfleet.brain.schemes import make_scheme
from skyfleet.config import FlightConfig, ScenarioError, load_scenario, replace
from skyfleet.flight.guidance import (
    ORBIT_GAIN_PER_S,
    TRAJECTORIES,
    orbit_radius_limit,
    orbit_velocity,
    velocity_command,
)
from skyfleet.lacnet.env import LacnetEnv

V_MAX = 25.0


def test_on_the_circle_the_command_is_tangential_at_the_speed():
    # station at (100, 200), aircraft 60 m east of it on a 60 m circle: counter-clockwise
    # at +10 m/s is due north, clockwise (−10 m/s) due south, no radial part
    v = orbit_velocity(np.array([160.0, 200.0]), np.array([100.0, 200.0]), 10.0, 60.0, V_MAX)
    np.testing.assert_allclose(v, [0.0, 10.0], atol=1e-12)
    v = orbit_velocity(np.array([100.0, 140.0]), np.array([100.0, 200.0]), -10.0, 60.0, V_MAX)
    np.testing.assert_allclose(v, [-10.0, 0.0], atol=1e-12)  # south of it, clockwise: west


def test_inside_the_circle_it_moves_out_and_turns_in_proportion():
    # 30 m north of the station on a 60 m circle: radial 0.5/s × 30 m = 15 m/s north,
    # tangential 10 × 30/60 = 5 m/s, counter-clockwise at north = west
    v = orbit_velocity(np.array([0.0, 30.0]), np.zeros(2), 10.0, 60.0, V_MAX)
    np.testing.assert_allclose(v, [-5.0, ORBIT_GAIN_PER_S * 30.0], atol=1e-12)
    # at the station itself it leaves along +x at the radial rate, capped by v_max
    np.testing.assert_allclose(orbit_velocity(np.zeros(2), np.zeros(2), 10.0, 60.0, V_MAX), [25, 0])
    np.testing.assert_allclose(orbit_velocity(np.zeros(2), np.zeros(2), 10.0, 20.0, V_MAX), [10, 0])


def test_outside_it_closes_in_and_the_command_never_exceeds_v_max():
    v = orbit_velocity(np.array([0.0, -100.0]), np.zeros(2), 24.0, 60.0, V_MAX)
    # radial −0.5 × 40 = −20 (towards the station: +y), tangential 24 at south = +x; |v| 31.2
    want = np.array([24.0, 20.0]) * (V_MAX / np.hypot(24.0, 20.0))
    np.testing.assert_allclose(v, want, atol=1e-12)
    rng = np.random.default_rng(0)
    many = orbit_velocity(
        rng.uniform(-500, 500, (1000, 2)),
        rng.uniform(-500, 500, (1000, 2)),
        rng.uniform(-V_MAX, V_MAX, 1000),
        rng.uniform(0, 100, 1000),
        V_MAX,
    )
    assert np.all(np.hypot(many[:, 0], many[:, 1]) <= V_MAX + 1e-9)


def test_speed_zero_holds_and_radius_zero_holds_at_the_station():
    assert np.all(orbit_velocity(np.zeros(2), np.zeros(2), 0.0, 0.0, V_MAX) == 0.0)
    assert np.all(orbit_velocity(np.zeros(2), np.zeros(2), 12.0, 0.0, V_MAX) == 0.0)
    # on the circle at speed 0 it stays where it is
    assert np.all(orbit_velocity(np.array([0.0, 40.0]), np.zeros(2), 0.0, 40.0, V_MAX) == 0.0)
    # the velocity trajectory passes the action through
    a = np.array([[3.0, -4.0]])
    np.testing.assert_array_equal(velocity_command("velocity", a, a, a, V_MAX), a)


def test_the_radius_cap_keeps_every_two_circles_d_min_apart():
    # stations at (0,0), (150,0) and (0,400): nearest 150, 150 and 400 m; d_min 50 m
    st = np.array([[0.0, 0.0], [150.0, 0.0], [0.0, 400.0]])
    np.testing.assert_allclose(orbit_radius_limit(st, 50.0), [50.0, 50.0, 175.0])
    assert orbit_radius_limit(st[:1], 50.0)[0] == np.inf  # alone: no cap
    assert orbit_radius_limit(np.array([[0.0, 0.0], [30.0, 0.0]]), 50.0).tolist() == [0, 0]
    # batched (E, N, 2) stations give (E, N)
    assert orbit_radius_limit(np.stack([st, st]), 50.0).shape == (2, 3)
    # the command keeps the chord inside the cap: 80 m asked with a 50 m cap flies a circle of
    # 50/√2 m, and a 2.5 s command at most 50/√2/2.5 m/s along it
    r = 50.0 / np.sqrt(2.0)
    on = np.array([[r, 0.0]])
    cap = np.array([50.0])
    v = velocity_command("orbit", np.array([[10.0, 80.0]]), on, np.zeros((1, 2)), V_MAX, cap)
    np.testing.assert_allclose(v, [[0.0, 10.0]], atol=1e-12)  # no period given: the speed asked
    v = velocity_command("orbit", np.array([[-20.0, 80.0]]), on, np.zeros((1, 2)), V_MAX, cap, 2.5)
    np.testing.assert_allclose(v, [[0.0, -r / 2.5]], atol=1e-12)


def test_the_scenario_names_a_known_trajectory_in_one_line():
    assert FlightConfig().trajectory == "velocity"
    for t in TRAJECTORIES:
        FlightConfig(trajectory=t)
    with pytest.raises(ScenarioError, match='trajectory.*"velocity", "orbit"'):
        FlightConfig(trajectory="spiral")


class _Orbiting:
    """Greedy offloading, every aircraft ordering one orbit (speed, radius)."""

    def __init__(self, speed: float, radius: float) -> None:
        self.inner = make_scheme("greedy")
        self.speed, self.radius = speed, radius

    def reset(self, env, seed):
        self.inner.reset(env, seed)

    def act(self, obs, mask):
        target, control = self.inner.act(obs, mask)
        control = np.array(np.broadcast_to(control, (obs.shape[0], 4)))
        control[:, 0], control[:, 1] = self.speed, self.radius
        return target, control


def test_the_widest_orbits_asked_for_need_no_separation_hold():
    sc = load_scenario(
        "baseline", ["sim.slots=60", 'trust.engine="closed_form"', 'flight.trajectory="orbit"']
    )
    env = LacnetEnv(sc, seed=7)
    env.reset_arrays(7)
    scheme = _Orbiting(24.0, sc.flight.orbit_radius_max_m)
    scheme.reset(env, 7)
    for _ in range(sc.sim.slots):
        env.step_arrays(*scheme.act(env.observations, env.action_mask))
    assert env.metrics.held == 0
    d = env.fleet.pos_enu_m[:, :2] - env.station_xy
    # within its cap, up to a slot's chord at 24 m/s past the circle
    assert np.all(np.hypot(d[:, 0], d[:, 1]) <= env.orbit_limit_m + 24.0 * 2.5)


def test_a_fleet_on_orbits_keeps_its_stations_and_flies_at_the_cheap_speed():
    sc = load_scenario(
        "baseline", ["sim.slots=80", 'trust.engine="closed_form"', 'flight.trajectory="orbit"']
    )
    env = LacnetEnv(sc, seed=3)
    env.reset_arrays(3)
    scheme = _Orbiting(10.0, 60.0)
    scheme.reset(env, 3)
    station = env.station_xy.copy()
    np.testing.assert_array_equal(station, env.fleet.pos_enu_m[:, :2])
    dist, speed = [], []
    for _ in range(sc.sim.slots):
        env.step_arrays(*scheme.act(env.observations, env.action_mask))
        d = env.fleet.pos_enu_m[:, :2] - station
        dist.append(np.hypot(d[:, 0], d[:, 1]))
        speed.append(env.fleet.speed_mps.copy())
    dist, speed = np.array(dist)[20:], np.array(speed)[20:]  # after the climb-out
    # on a 60 m circle: a 2.5 s slot at 10 m/s is a 25 m chord, so the distance stays within
    # [60, √(60² + 25²) = 65] up to the radial correction's overshoot
    assert 45.0 < dist.min() and dist.max() < 75.0
    assert np.median(speed) == pytest.approx(10.0, abs=1.5)
    assert env.metrics.held == 0  # stations ≥ d_min apart: the circles never meet here
    # the stations stay put: the orbit is about where each aircraft was launched
    np.testing.assert_array_equal(env.station_xy, station)


def test_orbiting_costs_less_propulsion_energy_than_hovering():
    """P(0) = P0 + P_i = 168.49 W; P(10 m/s) ≈ 126 W (Zeng et al.'s constants): a fleet on 60 m
    orbits at 10 m/s spends about a quarter less per aircraft than the same fleet holding."""
    out = {}
    for name, speed in (("hover", 0.0), ("orbit", 10.0)):
        sc = load_scenario(
            "baseline",
            ["sim.slots=60", 'trust.engine="closed_form"', 'flight.trajectory="orbit"'],
        )
        env = LacnetEnv(sc, seed=5)
        env.reset_arrays(5)
        scheme = _Orbiting(speed, 60.0 if speed else 0.0)
        scheme.reset(env, 5)
        for _ in range(sc.sim.slots):
            env.step_arrays(*scheme.act(env.observations, env.action_mask))
        out[name] = env.summary()
    hover = out["hover"]["energy_system_per_uav_j"]
    orbit = out["orbit"]["energy_system_per_uav_j"]
    dt = 2.5
    assert hover == pytest.approx(168.49 * dt, rel=0.02)  # holding: hover power, plus tasks
    assert 0.70 < orbit / hover < 0.82  # 126/168.5 = 0.75, plus the climb-out and tasks


def test_an_orbit_policy_is_refused_where_the_scenario_flies_velocities():
    from skyfleet.brain.policy import PolicyScheme
    from skyfleet.errors import UsageError

    sc = replace(
        load_scenario("baseline", ["sim.slots=2", 'trust.engine="closed_form"']),
        **{"flight.trajectory": "velocity"},
    )
    env = LacnetEnv(sc, seed=0)
    env.reset_arrays(0)
    with pytest.raises(UsageError, match=r"flight.trajectory orbit \(scenario has velocity\)"):
        PolicyScheme("bundled").reset(env, 0)
