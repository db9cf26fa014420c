"""MavlinkFleet, the agent side of the vehicle link: the pure parts by hand (geodesy, the
lockstep file against the vehicles' own code, telemetry decoding, setpoint shaping and the d_min
rule), then two real `python -m sitl` vehicles over UDP on a lockstep clock this test steps.

Integration tolerances (stated): after take-off every vehicle is within 1 m of 30 m; flying
5 m/s north for 10 s of sim time moves each 50 m minus the Ruckig ramp (1.75 s from rest at
a_max = 4, j_max = 8: 4.4 m) and the autopilot's lag, accepted in [42, 50] m, with east and up
drift < 1 m and the final speed 5 ± 0.3 m/s; setpoints ≥ 10 Hz of sim time; separation never
below d_min − 1 m, also when two vehicles are commanded straight at each other.
"""

from __future__ import annotations

import contextlib
import math
import struct
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2
from sitl_helpers import VehicleProcess, free_base_port

from skyfleet.config import FlightConfig
from skyfleet.flight.geo import enu_to_geodetic, geodetic_to_enu
from skyfleet.flight.lockstep import TICK_S, LockstepDriver, create_lockstep_file
from skyfleet.flight.mavlink_fleet import (
    GUIDED,
    VELOCITY_ONLY_MASK,
    FleetError,
    MavlinkFleet,
    SetpointShaper,
    TelemetryState,
    parse_address,
    separation_limit,
)

CFG = FlightConfig()
ORIGIN = (CFG.origin_lat_deg, CFG.origin_lon_deg, CFG.origin_alt_m)


# ===================================================================================== geodesy
def test_geo_hand_values_at_the_equator():
    # One degree of latitude / longitude at the equator: a(1 − e²)·π/180 and a·π/180.
    lat, lon, alt = enu_to_geodetic(111_319.4908, 110_574.2758, 5.0, 0.0, 0.0, 100.0)
    assert lat == pytest.approx(1.0, abs=1e-9)
    assert lon == pytest.approx(1.0, abs=1e-9)
    assert alt == 105.0
    e, n, u = geodetic_to_enu(1.0, 1.0, 105.0, 0.0, 0.0, 100.0)
    assert (e, n, u) == pytest.approx((111_319.4908, 110_574.2758, 5.0), abs=1e-3)


def test_geo_round_trip():
    rng = np.random.default_rng(0)
    for east, north, up in rng.uniform([-5000, -5000, -100], [5000, 5000, 500], (200, 3)):
        geo = enu_to_geodetic(east, north, up, *ORIGIN)
        back = geodetic_to_enu(*geo, *ORIGIN)
        assert np.abs(np.subtract(back, (east, north, up))).max() < 1e-3


# ============================================================================== lockstep file
def test_lockstep_file_both_sides_agree(tmp_path):
    from sitl.clock import LockstepClock
    from sitl.clock import create_lockstep_file as sitl_create

    ours, theirs = tmp_path / "ours", tmp_path / "theirs"
    create_lockstep_file(ours, 3)
    sitl_create(theirs, 3)
    assert ours.read_bytes() == theirs.read_bytes()
    assert ours.read_bytes()[:8] == b"SKYCLK01" and len(ours.read_bytes()) == 24 + 3 * 8

    drv = LockstepDriver(theirs)
    clocks = [LockstepClock(theirs, i, quantum_s=0.1) for i in range(3)]
    try:
        assert drv.count == 3 and drv.limit() == math.inf
        np.testing.assert_array_equal(drv.times(), [0.0, 0.0, 0.0])
        clocks[0].publish(0.5)
        clocks[1].publish(0.25)
        clocks[2].publish(0.3)
        np.testing.assert_array_equal(drv.times(), [0.5, 0.25, 0.3])
        assert drv.slowest() == 0.25
        assert clocks[1].allowed_s(0.25) == pytest.approx(0.35)  # quantum ahead of slowest
        drv.set_limit(0.3)
        assert clocks[1].allowed_s(0.25) == 0.3  # the driver's cap binds
        assert not drv.wait_until(0.3, timeout_s=0.01)
        clocks[1].close()  # an exited vehicle reads +inf and no longer holds anyone back
        assert drv.times()[1] == math.inf
        assert drv.wait_until(0.3, timeout_s=0.01)
        assert struct.unpack_from("<d", theirs.read_bytes(), 16)[0] == 0.3
    finally:
        for c in (clocks[0], clocks[2]):
            c.close()
        drv.close()
    assert TICK_S == pytest.approx(0.02)


def test_lockstep_driver_refuses_other_files(tmp_path):
    bad = tmp_path / "bad"
    bad.write_bytes(b"NOTCLOCK" + bytes(40))
    with pytest.raises(ValueError, match="not a lockstep clock file"):
        LockstepDriver(bad)


# ================================================================================== telemetry
def _gpi(east, north, up, vn=0.0, ve=0.0, vd=0.0, t_ms=1234):
    lat, lon, alt = enu_to_geodetic(east, north, up, *ORIGIN)
    return mavlink2.MAVLink_global_position_int_message(
        t_ms, round(lat * 1e7), round(lon * 1e7), round(alt * 1000), round(up * 1000),
        round(vn * 100), round(ve * 100), round(vd * 100), 0,
    )  # fmt: skip


def test_telemetry_state_from_hand_built_messages():
    st = TelemetryState(CFG, 2)
    assert not st.known().any()
    st.update(0, _gpi(100.0, 200.0, 30.0, vn=3.0, ve=-4.0, vd=-1.0), now_s=7.0)
    np.testing.assert_allclose(st.pos_enu_m[0], (100.0, 200.0, 30.0), atol=0.015)  # 1e-7 deg
    np.testing.assert_allclose(st.vel_enu_mps[0], (-4.0, 3.0, 1.0))
    assert st.alt_rel_m[0] == 30.0 and st.vehicle_time_s[0] == 1.234 and st.last_heard_s[0] == 7
    armed = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED | mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    st.update(0, mavlink2.MAVLink_heartbeat_message(2, 3, armed, GUIDED, 4, 3), 7.1)
    st.update(1, mavlink2.MAVLink_heartbeat_message(2, 3, 1, 5, 3, 3), 7.1)
    assert st.armed.tolist() == [True, False] and st.mode.tolist() == [GUIDED, 5]
    on_ground = mavlink2.MAV_LANDED_STATE_ON_GROUND
    st.update(0, mavlink2.MAVLink_extended_sys_state_message(0, 2), 7.2)  # in air
    st.update(1, mavlink2.MAVLink_extended_sys_state_message(0, on_ground), 7.2)
    assert st.landed.tolist() == [False, True]
    assert st.landed_state.tolist() == [mavlink2.MAV_LANDED_STATE_IN_AIR, on_ground]
    assert st.known().tolist() == [True, False]  # vehicle 2: no position yet
    st.update(1, mavlink2.MAVLink_command_ack_message(400, 0), 7.3)
    st.update(1, mavlink2.MAVLink_command_ack_message(22, mavlink2.MAV_RESULT_IN_PROGRESS), 7.3)
    st.update(1, mavlink2.MAVLink_statustext_message(4, b"PreArm: not landed"), 7.3)
    assert st.acks == {(1, 400): 0} and st.last_text[1] == "PreArm: not landed"
    st.update(1, _gpi(130.0, 240.0, 0.0), 7.4)
    assert st.update_separation() == pytest.approx(math.hypot(30, 40, 30), abs=0.03)
    st.landed[0] = True  # two parked vehicles do not count
    st.update(0, _gpi(131.0, 240.0, 0.0), 7.5)
    assert st.update_separation() == math.inf
    assert st.min_separation_m == pytest.approx(math.hypot(30, 40, 30), abs=0.03)


def test_parse_address():
    assert parse_address("udpout:127.0.0.1:14550") == ("127.0.0.1", 14550)
    assert parse_address(("localhost", 14560)) == ("127.0.0.1", 14560)
    with pytest.raises(ValueError, match="expected udpout"):
        parse_address("udpout:14550")


# ==================================================================================== shaping
def _shaper(n=2, margin=4.5):
    return SetpointShaper(CFG, n, 0.1, margin)


FAR = np.array([[0.0, 0.0, 30.0], [1000.0, 0.0, 30.0]])
ACTIVE = np.array([True, True])


def test_shaper_clamps_the_norm_to_v_max():
    sh = _shaper()
    want = np.array([[30.0, 40.0, 9.0], [3.0, 4.0, 0.0]])
    for _ in range(200):
        out = sh.shape(want, FAR, ACTIVE)
        assert np.hypot(out[:, 0], out[:, 1]).max() <= CFG.v_max_mps
    # by hand: (30, 40) has norm 50, scaled to 25 → (15, 20), just under v_max; vz to 2.5
    np.testing.assert_allclose(out[0], (15.0, 20.0, 2.5), atol=1e-3)
    assert math.hypot(out[0, 0], out[0, 1]) < CFG.v_max_mps
    np.testing.assert_allclose(out[1], (3.0, 4.0, 0.0), atol=1e-9)


def test_shaper_respects_ruckig_limits():
    sh = _shaper()
    want = np.array([[20.0, 0.0, 0.0], [0.0, -20.0, 0.0]])
    out = sh.shape(want, FAR, ACTIVE)
    # by hand, from rest with j = 8: v(0.1) = j·t²/2 = 0.04 m/s, a = 0.8 m/s²
    np.testing.assert_allclose(out[0, :2], (0.04, 0.0), atol=1e-9)
    np.testing.assert_allclose(sh.acc_xy_mps2[0], (0.8, 0.0), atol=1e-9)
    prev_v, prev_a = sh.vel_xy_mps.copy(), sh.acc_xy_mps2.copy()
    for k in range(100):
        want = want if k < 60 else -want  # reverse: decelerate through zero
        sh.shape(want, FAR, ACTIVE)
        dv = np.abs(sh.vel_xy_mps - prev_v)
        da = np.abs(sh.acc_xy_mps2 - prev_a)
        assert dv.max() <= CFG.a_max_mps2 * 0.1 + 1e-9
        assert np.abs(sh.acc_xy_mps2).max() <= CFG.a_max_mps2 + 1e-9
        assert da.max() <= CFG.j_max_mps3 * 0.1 + 1e-9
        prev_v, prev_a = sh.vel_xy_mps.copy(), sh.acc_xy_mps2.copy()


def test_separation_rule_refuses_a_closing_velocity_inside_d_min_plus_margin():
    pos = np.array([[0.0, 0.0, 30.0], [52.0, 0.0, 30.0]])  # inside 50 + 4.5
    vel = np.array([[5.0, 3.0, 0.0], [-2.0, 0.0, 0.0]])
    out, limited = separation_limit(vel, pos, 50.0, 4.5, 4.0)
    np.testing.assert_allclose(out, [[0.0, 3.0, 0.0], [0.0, 0.0, 0.0]])  # sideways kept
    assert limited.all()
    away = np.array([[-5.0, 0.0, 0.0], [5.0, 1.0, 0.0]])
    out, limited = separation_limit(away, pos, 50.0, 4.5, 4.0)
    np.testing.assert_array_equal(out, away)  # opening the gap is always allowed
    assert not limited.any()


def test_separation_rule_braking_envelope_by_hand():
    # gap 16 m beyond d_min + margin: each may close at √(a·g) = √(4·16) = 8 m/s
    pos = np.array([[0.0, 0.0, 30.0], [70.5, 0.0, 30.0]])
    vel = np.array([[10.0, 0.0, 0.0], [-6.0, 0.0, 0.0]])
    out, limited = separation_limit(vel, pos, 50.0, 4.5, 4.0)
    np.testing.assert_allclose(out[:, 0], [8.0, -6.0])
    assert limited.tolist() == [True, False]
    # measured closing 4 m/s with a 0.5 s lag: gap 16 − 2 = 14 m → √56
    meas = np.array([[4.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    out, _ = separation_limit(vel, pos, 50.0, 4.5, 4.0, measured_enu_mps=meas, lag_s=0.5)
    assert out[0, 0] == pytest.approx(math.sqrt(56.0))
    # an inactive aircraft is an obstacle but is not changed
    out, limited = separation_limit(vel, pos, 50.0, 4.5, 4.0, active=np.array([False, True]))
    np.testing.assert_allclose(out[:, 0], [10.0, -6.0])


def test_separation_rule_between_two_neighbours_holds():
    pos = np.array([[0.0, 0.0, 30.0], [-52.0, 0.0, 30.0], [40.0, 35.0, 30.0]])
    vel = np.array([[-3.0, 4.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    out, limited = separation_limit(vel, pos, 50.0, 4.5, 4.0)
    for j in (1, 2):
        assert out[0] @ (pos[j] - pos[0]) <= 1e-9  # closes on neither neighbour
    assert limited[0]


def test_shaper_hands_the_cut_velocity_back_to_ruckig():
    sh = _shaper()
    sh.reset(0, [5.0, 0.0])
    sh.reset(1, [-5.0, 0.0])
    pos = np.array([[0.0, 0.0, 30.0], [53.0, 0.0, 30.0]])
    out = sh.shape(np.array([[5.0, 0.0, 0.0], [-5.0, 0.0, 0.0]]), pos, ACTIVE)
    np.testing.assert_allclose(out[:, :2], 0.0, atol=1e-12)
    np.testing.assert_allclose(sh.vel_xy_mps, 0.0, atol=1e-12)
    np.testing.assert_array_equal(sh.acc_xy_mps2, 0.0)
    assert sh.limited.all()


# =============================================================================== integration
SPOTS = [(100.0, 100.0), (180.0, 100.0)]
"""Two vehicles 80 m apart east-west (d_min = 50 m), ENU from the config origin."""


@contextlib.contextmanager
def sitl_vehicles(agl_m, clock=None, speedup=None):
    """`python -m sitl` vehicles at SPOTS, `agl_m` up (0: on the ground), on the lockstep
    `clock` file or at `speedup`; always stopped afterwards."""
    base = free_base_port(len(SPOTS))
    vehicles: list[VehicleProcess] = []
    try:
        for i, (east, north) in enumerate(SPOTS):
            lat, lon, alt = enu_to_geodetic(east, north, 0.0, *ORIGIN)
            argv = ["--home", f"{lat!r},{lon!r},{alt!r}", "--spawn-agl-m", str(agl_m)]
            if clock is not None:
                argv += ["--lockstep-file", str(clock), "--lockstep-index", str(i)]
            vehicles.append(VehicleProcess(*argv, base_port=base, instance=i, speedup=speedup))
        yield vehicles
    finally:
        for v in vehicles:
            v.stop()


@contextlib.contextmanager
def lockstep_fleet(tmp_path, agl_m):
    """A connected fleet of vehicles on one lockstep clock that the fleet steps (capped at 0
    until it does); yields (fleet, driver)."""
    clock = tmp_path / "lockstep.clock"
    create_lockstep_file(clock, len(SPOTS), limit_s=0.0)
    with LockstepDriver(clock) as drv, sitl_vehicles(agl_m, clock=clock) as vehicles:
        addrs = [f"udpout:127.0.0.1:{v.port}" for v in vehicles]
        fleet = MavlinkFleet(addrs, CFG, drv.slowest, advance=drv.step)
        try:
            fleet.connect(timeout_s=10.0)
            yield fleet, drv
        finally:
            fleet.close()


def fly(fleet, drv, seconds):
    """Spin the fleet's loop for `seconds` of lockstep sim time."""
    end = drv.slowest() + seconds
    while drv.slowest() < end - 1e-6:
        fleet.spin()


def test_take_off_from_the_ground_fly_north_and_land(tmp_path):
    wall0 = time.monotonic()
    with lockstep_fleet(tmp_path, 0.0) as (fleet, drv):
        assert fleet.landed.all() and not fleet.armed.any()
        fleet.take_off(np.array([30.0, 30.0]))
        assert (fleet.mode == GUIDED).all() and fleet.armed.all() and not fleet.landed.any()
        assert np.abs(fleet.state.alt_rel_m - 30.0).max() <= 1.0  # the climb completed
        assert (fleet.state.landed_state == mavlink2.MAV_LANDED_STATE_IN_AIR).all()
        fly(fleet, drv, 1.0)
        p0 = fleet.pos_enu_m.copy()
        fleet.command([[0.0, 5.0, 0.0], [0.0, 5.0, 0.0]])
        t0 = drv.slowest()
        fly(fleet, drv, 10.0)
        moved = fleet.pos_enu_m - p0
        assert drv.slowest() - t0 == pytest.approx(10.0, abs=0.11)
        assert ((moved[:, 1] >= 42.0) & (moved[:, 1] <= 50.0)).all(), moved
        assert np.abs(moved[:, [0, 2]]).max() < 1.0, moved
        assert np.abs(fleet.vel_enu_mps[:, 1] - 5.0).max() < 0.3, fleet.vel_enu_mps
        assert (fleet.setpoint_hz() >= 10.0 - 1e-6).all(), fleet.setpoint_hz()
        assert fleet.min_separation_m() >= CFG.d_min_m - 1.0
        fleet.hold()
        fly(fleet, drv, 3.0)
        fleet.land()
        fleet.wait_landed(timeout_s=60.0)
        assert fleet.landed.all() and not fleet.armed.any()
        assert np.abs(fleet.pos_enu_m[:, 2]).max() < 0.3
    assert time.monotonic() - wall0 < 30.0


def test_take_over_hovering_vehicles_and_keep_d_min(tmp_path):
    with lockstep_fleet(tmp_path, 30.0) as (fleet, drv):
        assert not fleet.landed.any() and fleet.armed.all() and (fleet.mode != GUIDED).all()
        fleet.take_off(np.array([60.0, 60.0]))  # airborne: taken over where they are
        assert (fleet.mode == GUIDED).all()
        assert np.abs(fleet.state.alt_rel_m - 30.0).max() < 1.0
        fleet.command([[5.0, 0.0, 0.0], [-5.0, 0.0, 0.0]])  # straight at each other
        fly(fleet, drv, 12.0)
        gap = float(np.linalg.norm(fleet.pos_enu_m[1] - fleet.pos_enu_m[0]))
        assert CFG.d_min_m <= gap < 60.0  # they closed in, and stopped outside d_min
        assert fleet.min_separation_m() >= CFG.d_min_m - 1.0, fleet.min_separation_m()
        assert np.abs(fleet.vel_enu_mps).max() < 1.0
        assert (fleet.setpoint_hz() >= 10.0 - 1e-6).all()
        fleet.rtl()
        fly(fleet, drv, 1.5)
        assert (fleet.mode == 6).all()


def test_wall_clock_vehicles_at_a_speedup():
    # No lockstep: sim time is 5 × wall time on both sides; the fleet waits on its socket.
    with sitl_vehicles(30.0, speedup=5.0) as vehicles:
        w0 = time.monotonic()
        fleet = MavlinkFleet(
            [("127.0.0.1", v.port) for v in vehicles], CFG, lambda: 5.0 * (time.monotonic() - w0)
        )
        try:
            fleet.connect(timeout_s=5.0)
            fleet.take_off(np.array([30.0, 30.0]), timeout_s=10.0)
            p0 = fleet.pos_enu_m.copy()
            fleet.command([[0.0, 4.0, 0.0], [0.0, 4.0, 0.0]])
            fleet.run_for(6.0)
            moved = fleet.pos_enu_m - p0
        finally:
            fleet.close()
    # 6 s at 4 m/s less the ramp (1.5 s: 3 m) and the lag; slack for a loaded machine
    assert ((moved[:, 1] > 15.0) & (moved[:, 1] < 24.0)).all(), moved
    assert np.abs(moved[:, 0]).max() < 1.0
    assert (fleet.setpoint_hz() > 9.5).all(), fleet.setpoint_hz()


def test_connect_names_the_vehicle_that_did_not_answer():
    base = free_base_port(1)
    fleet = MavlinkFleet([("127.0.0.1", base)], CFG, time.monotonic)
    try:
        with pytest.raises(FleetError, match=rf"vehicle 1 at udpout:127.0.0.1:{base} sent no"):
            fleet.connect(timeout_s=0.3)
    finally:
        fleet.close()
    assert VELOCITY_ONLY_MASK == 0b0000_1101_1100_0111
