"""Kinematic fleet: Ruckig limits, C1 (v_max·Δt), C2 (d_min), area boundary, determinism."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pytest

from skyfleet.config import FlightConfig
from skyfleet.flight.kinematics import KinematicFleet
from skyfleet.flight.separation import (
    enforce_separation,
    min_separation_m,
    pairwise_distance_m,
    place_initial,
    violating_pairs,
)
from skyfleet.flight.smoothing import RuckigError, RuckigSmoother

CFG = FlightConfig()
DT = 2.0
TOL = 1e-9


def _fleet(n: int = 20, seed: int = 0, cfg: FlightConfig = CFG) -> KinematicFleet:
    fleet = KinematicFleet(cfg, n, DT)
    fleet.reset(place_initial(cfg, n, np.random.default_rng(seed)))
    return fleet


def _check_invariants(fleet: KinematicFleet, prev: np.ndarray, z0: np.ndarray) -> None:
    cfg = fleet.cfg
    step = np.linalg.norm(fleet.pos_enu_m[:, :2] - prev[:, :2], axis=1)
    assert step.max() <= cfg.v_max_mps * DT + TOL, "C1 violated"
    assert min_separation_m(fleet.pos_enu_m) >= cfg.d_min_m - TOL, "C2 violated"
    xy = fleet.pos_enu_m[:, :2]
    assert xy.min() >= 0.0 and (xy <= [cfg.area_x_m, cfg.area_y_m]).all(), "left the area"
    np.testing.assert_array_equal(fleet.pos_enu_m[:, 2], z0)
    assert fleet.speed_mps.max() <= cfg.v_max_mps + TOL
    assert np.abs(fleet.acc_enu_mps2).max() <= cfg.a_max_mps2 + 1e-9
    np.testing.assert_allclose(fleet.speed_mps, np.linalg.norm(fleet.vel_enu_mps, axis=1))
    assert not (fleet.held & fleet.pushed).any()
    assert (fleet.vel_enu_mps[fleet.held] == 0).all()


# ----------------------------------------------------------------------------- Ruckig smoothing


def test_ruckig_hand_trajectory() -> None:
    # From rest to 2 m/s with a_max = 4, j_max = 8: a jerk-limited S-curve of 1 s covering 1 m,
    # then 1 s at 2 m/s: 3 m after the 2 s slot, at rest acceleration.
    sm = RuckigSmoother(2, 2.0, 4.0, 8.0)
    p, v, a = sm.step(np.zeros(2), np.zeros(2), np.zeros(2), np.array([2.0, -2.0]))
    np.testing.assert_allclose(p, [3.0, -3.0], atol=1e-9)
    np.testing.assert_allclose(v, [2.0, -2.0], atol=1e-9)
    np.testing.assert_allclose(a, [0.0, 0.0], atol=1e-9)


def test_ruckig_respects_per_axis_acceleration_limit() -> None:
    rng = np.random.default_rng(4)
    n = 40
    sm = RuckigSmoother(n, 0.5, 4.0, 8.0)
    p, v, a = np.zeros(n), np.zeros(n), np.zeros(n)
    for _ in range(400):
        target = rng.uniform(-25, 25, n)
        p2, v2, a2 = sm.step(p, v, a, target)
        assert np.abs(a2).max() <= 4.0 + 1e-9
        assert np.abs(v2 - v).max() <= 4.0 * 0.5 + 1e-9  # |Δv| ≤ a_max·Δt
        assert np.abs(a2 - a).max() <= 8.0 * 0.5 + 1e-9  # |Δa| ≤ j_max·Δt
        p, v, a = p2, v2, a2
    assert sm.last_result.name in ("Working", "Finished")


def test_ruckig_error_is_raised_with_result() -> None:
    sm = RuckigSmoother(2, 1.0, 4.0, 8.0)
    with pytest.raises(RuckigError, match="Ruckig update failed"):
        sm.step(np.zeros(2), np.zeros(2), np.zeros(2), np.array([np.nan, 0.0]))


def test_fleet_acceleration_limited_from_rest() -> None:
    fleet = KinematicFleet(CFG, 1, DT)
    fleet.reset(np.array([[1000.0, 1000.0, 70.0]]))
    fleet.step(np.array([[25.0, -15.0]]))
    # One 2 s slot from rest: jerk 8 for 0.5 s (to a = 4, +1 m/s) then a = 4 for 1.5 s (+6 m/s):
    # 7 m/s per axis, still accelerating, 1/6·8·0.5³ + 1·1.5 + 0.5·1.5·6 + ... = 6.1667 m.
    np.testing.assert_allclose(fleet.vel_enu_mps[0], [7.0, -7.0], atol=1e-9)
    np.testing.assert_allclose(fleet.acc_enu_mps2[0], [4.0, -4.0], atol=1e-9)
    np.testing.assert_allclose(fleet.pos_enu_m[0, :2], [1000 + 37 / 6, 1000 - 37 / 6], atol=1e-9)


# ----------------------------------------------------------------------------- C1 / C2 / area


def test_c1_c2_random_commands_thousands_of_steps() -> None:
    fleet = _fleet(20, seed=1)
    rng = np.random.default_rng(2)
    z0 = fleet.pos_enu_m[:, 2].copy()
    for _ in range(2000):
        prev = fleet.pos_enu_m.copy()
        fleet.step(rng.uniform(-60, 60, (20, 2)))
        _check_invariants(fleet, prev, z0)


def test_c1_c2_adversarial_all_steered_at_one_point() -> None:
    cfg = dataclasses.replace(CFG, a_max_mps2=8.0, j_max_mps3=20.0)
    fleet = _fleet(20, seed=3, cfg=cfg)
    z0 = fleet.pos_enu_m[:, 2].copy()
    target = np.array([1000.0, 1000.0])
    held_total = 0
    for k in range(1500):
        prev = fleet.pos_enu_m.copy()
        if k % 300 < 200:
            cmd = 10.0 * (target - prev[:, :2])  # far beyond v_max, straight at the point
        else:
            cmd = -10.0 * (target - prev[:, :2])  # scatter again
        fleet.step(cmd)
        _check_invariants(fleet, prev, z0)
        held_total += int(fleet.held.sum())
    # The swarm actually got jammed (the guard had to act) ...
    assert held_total > 0
    # ... and a converged cluster is as tight as C2 allows.
    for _ in range(150):
        fleet.step(10.0 * (target - fleet.pos_enu_m[:, :2]))
    d = pairwise_distance_m(fleet.pos_enu_m)
    assert d.min() >= cfg.d_min_m - TOL
    assert np.linalg.norm(fleet.pos_enu_m[:, :2] - target, axis=1).min() < 2 * cfg.d_min_m


def test_c1_c2_corner_crowding() -> None:
    fleet = _fleet(20, seed=5)
    z0 = fleet.pos_enu_m[:, 2].copy()
    start = fleet.pos_enu_m[:, :2].sum(axis=1).mean()
    for _ in range(300):
        prev = fleet.pos_enu_m.copy()
        fleet.step(np.full((20, 2), -100.0))  # everybody into the (0, 0) corner
        _check_invariants(fleet, prev, z0)
    # They crowd into the corner until the jam: the edges stop them, then the guard holds them.
    assert fleet.pos_enu_m[:, :2].sum(axis=1).mean() < 0.3 * start
    assert (fleet.pos_enu_m[:, :2] == 0.0).any(axis=1).sum() >= 5
    assert fleet.held.all()


def test_boundary_stops_outward_velocity_and_resets_axis() -> None:
    cfg = dataclasses.replace(CFG, d_min_m=0.0)
    fleet = KinematicFleet(cfg, 1, DT)
    fleet.reset(np.array([[1990.0, 1000.0, 70.0]]))
    for _ in range(5):
        fleet.step(np.array([[20.0, 5.0]]))
    assert fleet.pos_enu_m[0, 0] == cfg.area_x_m
    assert fleet.vel_enu_mps[0, 0] == 0.0 and fleet.acc_enu_mps2[0, 0] == 0.0
    assert fleet.vel_enu_mps[0, 1] == pytest.approx(5.0)  # the other axis keeps flying
    # Moving back inward works from the reset axis.
    fleet.step(np.array([[-5.0, 0.0]]))
    assert fleet.pos_enu_m[0, 0] < cfg.area_x_m and fleet.vel_enu_mps[0, 0] < 0


def test_speed_clamped_to_vmax_on_diagonal_command() -> None:
    cfg = dataclasses.replace(CFG, d_min_m=0.0)
    fleet = KinematicFleet(cfg, 1, DT)
    fleet.reset(np.array([[200.0, 200.0, 70.0]]))
    for _ in range(8):
        prev = fleet.pos_enu_m.copy()
        fleet.step(np.array([[25.0, 25.0]]))  # per-axis fine, norm 35 m/s
        assert fleet.speed_mps[0] <= 25.0 + TOL
        assert np.linalg.norm(fleet.pos_enu_m[0, :2] - prev[0, :2]) <= 25.0 * DT + TOL
    assert fleet.speed_mps[0] == pytest.approx(25.0)
    np.testing.assert_allclose(fleet.vel_enu_mps[0], [25 / np.sqrt(2)] * 2)
    # Ruckig was given the clamped vector, so it has settled there (no lingering acceleration).
    np.testing.assert_allclose(fleet.acc_enu_mps2[0], [0.0, 0.0], atol=1e-9)


def test_head_on_pair_is_kept_apart() -> None:
    fleet = KinematicFleet(CFG, 2, DT)
    fleet.reset(np.array([[900.0, 1000.0, 70.0], [1000.0, 1000.0, 70.0]]))
    for _ in range(20):
        prev = fleet.pos_enu_m.copy()
        fleet.step(np.array([[25.0, 0.0], [-25.0, 0.0]]))
        _check_invariants(fleet, prev, np.array([70.0, 70.0]))
    assert fleet.held.any() or fleet.pushed.any()
    assert np.linalg.norm(fleet.pos_enu_m[0] - fleet.pos_enu_m[1]) == pytest.approx(
        CFG.d_min_m, abs=1.0
    )


def test_altitude_difference_counts_in_3d_separation() -> None:
    # 45 m apart in altitude, same xy column: 3-D distance must still reach 50 m.
    fleet = KinematicFleet(CFG, 2, DT)
    fleet.reset(np.array([[1000.0, 1000.0, 50.0], [1100.0, 1000.0, 95.0]]))
    for _ in range(20):
        fleet.step(np.array([[25.0, 0.0], [-25.0, 0.0]]))
        d = np.linalg.norm(fleet.pos_enu_m[0] - fleet.pos_enu_m[1])
        assert d >= CFG.d_min_m - TOL
        # They never pass through each other between slots (swept check).
        assert fleet.pos_enu_m[0, 0] < fleet.pos_enu_m[1, 0]
    horiz = fleet.pos_enu_m[1, 0] - fleet.pos_enu_m[0, 0]
    # They closed in to the 3-D limit: √(50² − 45²) ≈ 21.8 m horizontally, not 50 m.
    assert horiz == pytest.approx(np.sqrt(50.0**2 - 45.0**2), abs=2.0)


def test_no_tunnelling_through_each_other() -> None:
    # Same altitude, offset 10 m in y, flying head-on fast: slot ends alone could jump past.
    cfg = dataclasses.replace(CFG, a_max_mps2=50.0, j_max_mps3=500.0)
    fleet = KinematicFleet(cfg, 2, DT)
    fleet.reset(np.array([[900.0, 1000.0, 70.0], [1100.0, 1040.0, 70.0]]))
    fleet.step(np.array([[25.0, 0.0], [-25.0, 0.0]]))
    for _ in range(10):
        prev = fleet.pos_enu_m.copy()
        fleet.step(np.array([[25.0, 0.0], [-25.0, 0.0]]))
        from skyfleet.flight.separation import swept_squared_distances

        assert np.sqrt(swept_squared_distances(prev, fleet.pos_enu_m)[0, 1]) >= 50.0 - TOL
        assert fleet.pos_enu_m[0, 0] < fleet.pos_enu_m[1, 0]


# ----------------------------------------------------------------------------- separation guard


def test_enforce_separation_pure_hold_fallback() -> None:
    prev = np.array([[0.0, 0.0, 70.0], [100.0, 0.0, 70.0], [300.0, 0.0, 70.0]])
    cand = np.array([[40.0, 0.0, 70.0], [60.0, 0.0, 70.0], [310.0, 0.0, 70.0]])
    pos, held, pushed = enforce_separation(prev, cand, 50.0, 50.0, (2000.0, 2000.0), push_iters=0)
    np.testing.assert_array_equal(held, [True, True, False])
    np.testing.assert_array_equal(pos[:2], prev[:2])
    np.testing.assert_array_equal(pos[2], cand[2])
    assert not pushed.any()


def test_enforce_separation_push_resolves_simple_pair() -> None:
    prev = np.array([[0.0, 500.0, 70.0], [100.0, 500.0, 70.0]])
    cand = np.array([[30.0, 500.0, 70.0], [70.0, 500.0, 70.0]])
    pos, held, pushed = enforce_separation(prev, cand, 50.0, 50.0, (2000.0, 2000.0))
    assert not held.any() and pushed.all()
    assert np.linalg.norm(pos[0] - pos[1]) >= 50.0
    np.testing.assert_allclose(pos[:, 0], [25.0, 75.0], atol=1e-3)


def test_enforce_separation_collapse_to_one_point() -> None:
    prev = place_initial(
        dataclasses.replace(CFG, area_x_m=400.0, area_y_m=400.0), 12, np.random.default_rng(9)
    )
    cand = prev.copy()
    cand[:, :2] = 200.0  # everybody onto one spot (stacked in xy)
    budget = 400.0
    pos, held, pushed = enforce_separation(prev, cand, 50.0, budget, (400.0, 400.0))
    assert not violating_pairs(pos, 50.0).any()
    assert (np.linalg.norm(pos[:, :2] - prev[:, :2], axis=1) <= budget + TOL).all()
    np.testing.assert_array_equal(pos[held], prev[held])


def test_enforce_separation_rejects_infeasible_previous() -> None:
    prev = np.array([[0.0, 0.0, 70.0], [10.0, 0.0, 70.0]])
    with pytest.raises(ValueError, match="previous state was infeasible"):
        enforce_separation(prev, prev.copy(), 50.0, 0.0, (2000.0, 2000.0), push_iters=0)


# ----------------------------------------------------------------------------- placement, reset


def test_place_initial_feasible_and_deterministic() -> None:
    a = place_initial(CFG, 25, np.random.default_rng(42))
    b = place_initial(CFG, 25, np.random.default_rng(42))
    c = place_initial(CFG, 25, np.random.default_rng(43))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert min_separation_m(a) >= CFG.d_min_m
    assert (a[:, :2] >= 0).all() and (a[:, 0] <= CFG.area_x_m).all()
    assert (a[:, 2] >= 50).all() and (a[:, 2] <= 100).all()
    dense = dataclasses.replace(CFG, area_x_m=300.0, area_y_m=300.0)
    assert min_separation_m(place_initial(dense, 20, np.random.default_rng(0))) >= 50.0


def test_place_initial_impossible_has_clear_error() -> None:
    tiny = dataclasses.replace(CFG, area_x_m=100.0, area_y_m=100.0, altitude_max_m=50.0)
    with pytest.raises(ValueError, match=r"cannot place 30 aircraft 50.0 m apart"):
        place_initial(tiny, 30, np.random.default_rng(0), max_rounds=5)


def test_reset_validates() -> None:
    fleet = KinematicFleet(CFG, 2, DT)
    with pytest.raises(ValueError, match="shape"):
        fleet.reset(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="outside the area"):
        fleet.reset(np.array([[-5.0, 0.0, 60.0], [500.0, 0.0, 60.0]]))
    with pytest.raises(ValueError, match="altitude"):
        fleet.reset(np.array([[5.0, 0.0, 20.0], [500.0, 0.0, 60.0]]))
    with pytest.raises(ValueError, match="d_min"):
        fleet.reset(np.array([[5.0, 0.0, 60.0], [25.0, 0.0, 60.0]]))
    with pytest.raises(RuntimeError, match="before reset"):
        fleet.step(np.zeros((2, 2)))
    fleet.reset(np.array([[5.0, 0.0, 60.0], [500.0, 0.0, 60.0]]))
    with pytest.raises(ValueError, match="non-finite"):
        fleet.step(np.array([[np.nan, 0.0], [0.0, 0.0]]))
    with pytest.raises(ValueError, match="shape"):
        fleet.step(np.zeros((2, 3)))


def test_fleet_determinism() -> None:
    def run() -> np.ndarray:
        fleet = _fleet(10, seed=7)
        rng = np.random.default_rng(8)
        out = []
        for _ in range(100):
            fleet.step(rng.uniform(-30, 30, (10, 2)))
            out.append(fleet.pos_enu_m.copy())
        return np.array(out)

    np.testing.assert_array_equal(run(), run())


def test_propulsion_from_fleet_speed() -> None:
    fleet = _fleet(3)
    np.testing.assert_allclose(fleet.propulsion_power_w(), CFG.p0_w + CFG.pi_w)


def test_flight_and_channel_do_not_import_heavy_frameworks() -> None:
    code = (
        "import sys, skyfleet.flight, skyfleet.comms.channel\n"
        "bad = [m for m in ('torch', 'pettingzoo', 'gymnasium', 'rerun') if m in sys.modules]\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
