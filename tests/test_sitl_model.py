"""In-process checks of the flight model, controller, frames and clocks (no subprocesses)."""

from __future__ import annotations

import math
import socket

import pytest
from pymavlink.dialects.v20 import common as mavlink

import sitl.vehicle as sv
from sitl.airframe import AirframeConfig
from sitl.clock import LockstepClock, WallClock, create_lockstep_file
from sitl.control import ControlConfig
from sitl.geo import GeoOrigin
from sitl.vehicle import GUIDED, Vehicle, VehicleConfig

sv.DEBUG = True  # handler errors raise here instead of being counted


def _vehicle(wall=None, **kw) -> Vehicle:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    if wall is None:
        return Vehicle(VehicleConfig(**kw), s)
    return Vehicle(VehicleConfig(**kw), s, wall_s=wall)


def _run(v: Vehicle, seconds: float, each_tick=None) -> list[tuple]:
    log = []
    for _ in range(int(seconds * sv.TICK_HZ)):
        if each_tick:
            each_tick(v)
        v.tick(v.ctl.decimation)
        log.append((v.sim_s, v.pos_ned, v.vel_ned))
    return log


_gcs = mavlink.MAVLink(None, 255, 190)


def _setpoint(v: Vehicle, vn: float, ve: float, vd: float) -> None:
    msg = _gcs.set_position_target_local_ned_encode(
        0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0xDC7, 0, 0, 0, vn, ve, vd, 0, 0, 0, 0, 0
    )
    v.handle_datagram(msg.pack(_gcs), ("127.0.0.1", 9))


def test_hover_holds_altitude_and_position():
    v = _vehicle(spawn_agl_m=30.0)
    log = _run(v, 10.0)
    for _, (n, e, d), _ in log[100:]:
        assert abs(-d - 30.0) < 0.3 and math.hypot(n, e) < 0.2
    assert math.hypot(*log[-1][2]) < 0.05


def test_guided_velocity_is_flown_at_most_at_wpnav_speed_as_arducopter():
    """A stock vehicle (WPNAV_SPEED 1000 cm/s) takes a 20 m/s setpoint and flies 10 m/s."""
    v = _vehicle(spawn_agl_m=50.0)
    v._set_mode(GUIDED)
    log = _run(v, 10.0, lambda v: _setpoint(v, 20.0, 0.0, 0.0) if v.ticks % 5 == 0 else None)
    speeds = [math.hypot(vel[0], vel[1]) for _, _, vel in log]
    assert max(speeds) <= 12.0  # the position leash overshoots briefly, as ArduCopter's
    assert all(9.5 < x < 10.5 for x in speeds[-100:])
    assert v.counters.refused == 0


def test_guided_velocity_tracks_holds_altitude_and_is_limited_to_v_max():
    v = _vehicle(spawn_agl_m=50.0, params=(("WPNAV_SPEED", 2500.0),))
    v._set_mode(GUIDED)
    log = _run(v, 16.0, lambda v: _setpoint(v, 25.0, 0.0, 0.0) if v.ticks % 5 == 0 else None)
    speeds = [math.hypot(vel[0], vel[1]) for _, _, vel in log]
    assert max(speeds) <= 25.5
    assert min(speeds[-150:]) > 24.0  # the last 3 s at v_max
    assert all(abs(-p[2] - 50.0) < 2.5 for _, p, _ in log)
    assert abs(-log[-1][1][2] - 50.0) < 0.5  # altitude recovered at cruise
    # Beyond v_max and NaN: refused and counted; the vehicle keeps its last good setpoint.
    before = v.counters.refused
    _setpoint(v, 26.0, 0.0, 0.0)
    _setpoint(v, math.nan, 0.0, 0.0)
    assert v.counters.refused == before + 2
    assert v.guid.vel_ned_mps == (25.0, 0.0, 0.0)


def test_brake_then_hold_after_stop_command():
    v = _vehicle(spawn_agl_m=20.0)
    v._set_mode(GUIDED)
    _run(v, 6.0, lambda v: _setpoint(v, 0.0, 10.0, 0.0))
    log = _run(v, 6.0, lambda v: _setpoint(v, 0.0, 0.0, 0.0))
    assert math.hypot(*log[-1][2]) < 0.2
    assert abs(log[-1][1][1] - log[-50][1][1]) < 0.2


def test_takeoff_land_disarm_in_process():
    v = _vehicle(ready_after_s=0.0)
    v._set_mode(GUIDED)
    assert v._arm(True, False)[0] == mavlink.MAV_RESULT_ACCEPTED
    assert v._takeoff(10.0)[0] == mavlink.MAV_RESULT_ACCEPTED
    _run(v, 12.0)
    assert abs(-v.pos_ned[2] - 10.0) < 0.5 and not v.landed
    assert v._arm(False, False)[0] == mavlink.MAV_RESULT_FAILED  # disarm refused in the air
    v._set_mode(sv.LAND)
    _run(v, 30.0)
    assert v.landed and not v.armed and abs(v.pos_ned[2]) < 0.1


def test_geodetic_round_trip_and_skyfleet_enu_agree():
    from skyfleet.commands.sitl import enu_to_geodetic

    o = GeoOrigin(47.397742, 8.545594, 488.0)
    lat, lon, alt = o.to_geodetic(1234.5, -987.6, -55.0)
    n, e, d = o.to_ned_m(lat, lon, alt)
    assert (n, e, d) == pytest.approx((1234.5, -987.6, -55.0), abs=1e-6)
    lat2, lon2, alt2 = enu_to_geodetic(-987.6, 1234.5, 55.0, 47.397742, 8.545594, 488.0)
    assert (lat2, lon2, alt2) == pytest.approx((lat, lon, alt), abs=1e-9)
    # 1e-5 deg of latitude near 47.4° N is about 1.1119 m.
    assert o.to_ned_m(47.397752, 8.545594, 488.0)[0] == pytest.approx(1.1119, abs=0.001)


def test_configs_check_at_construction():
    with pytest.raises(ValueError, match="vel_hz = 33"):
        ControlConfig(physics_hz=250.0, vel_hz=33.0)
    with pytest.raises(ValueError, match="physics_hz = 50"):
        AirframeConfig(physics_hz=50.0)
    with pytest.raises(ValueError, match="instance = 300"):
        VehicleConfig(instance=300)
    with pytest.raises(ValueError, match="port 70550"):
        VehicleConfig(instance=0, base_port=70550)
    with pytest.raises(ValueError, match="multiple of 50"):
        VehicleConfig(physics_hz=275.0)
    with pytest.raises(ValueError, match="speedup"):
        WallClock(0.0)


def test_lockstep_clock_lets_each_vehicle_run_one_quantum_ahead(tmp_path):
    path = tmp_path / "clock"
    create_lockstep_file(path, 2)
    a, b = LockstepClock(path, 0, 0.02), LockstepClock(path, 1, 0.02)
    assert a.allowed_s(0.0) == pytest.approx(0.02)
    a.publish(0.02)
    assert a.allowed_s(0.02) == pytest.approx(0.02)  # waits for b
    b.publish(0.04)
    assert a.allowed_s(0.02) == pytest.approx(0.04)
    b.close()  # an exited vehicle no longer holds the others back
    assert a.allowed_s(0.02) == pytest.approx(0.04)
    a.close()
    with pytest.raises(ValueError, match="lockstep index 5"):
        LockstepClock(path, 5, 0.02)


def _target(
    v: Vehicle, frame: int, mask: int, x=0.0, y=0.0, z=0.0, vx=0.0, vy=0.0, vz=0.0, yaw=0.0
):
    msg = _gcs.set_position_target_local_ned_encode(
        0, 1, 1, frame, mask, x, y, z, vx, vy, vz, 0, 0, 0, yaw, 0
    )
    v.handle_datagram(msg.pack(_gcs), ("127.0.0.1", 9))


def test_body_frame_velocity_follows_the_heading():
    v = _vehicle(spawn_agl_m=20.0, yaw_deg=90.0)  # nose east
    v._set_mode(GUIDED)
    _run(v, 5.0, lambda v: _target(v, mavlink.MAV_FRAME_BODY_NED, 0xDC7, vx=4.0))
    vn, ve, _ = v.vel_ned
    assert ve == pytest.approx(4.0, abs=0.2) and abs(vn) < 0.2


def test_position_targets_local_offset_and_global_with_yaw():
    v = _vehicle(spawn_agl_m=20.0)
    v._set_mode(GUIDED)
    _target(v, mavlink.MAV_FRAME_LOCAL_NED, 0b1001_1111_1000, x=30.0, y=-10.0, z=-25.0, yaw=1.0)
    _run(v, 20.0)
    assert v.pos_ned == pytest.approx((30.0, -10.0, -25.0), abs=0.3)
    assert v.att[2] == pytest.approx(1.0, abs=0.05)
    _target(v, mavlink.MAV_FRAME_LOCAL_OFFSET_NED, 0b1101_1111_1000, x=0.0, y=10.0, z=0.0)
    _run(v, 15.0)
    assert v.pos_ned == pytest.approx((30.0, 0.0, -25.0), abs=0.3)
    lat, lon, _ = v.origin.to_geodetic(-5.0, 5.0, 0.0)
    msg = _gcs.set_position_target_global_int_encode(
        0,
        1,
        1,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        0b1101_1111_1000,
        int(lat * 1e7),
        int(lon * 1e7),
        15.0,
        0,
        0,
        0,
        0,
        0,
        0,
        0,
        0,
    )
    v.handle_datagram(msg.pack(_gcs), ("127.0.0.1", 9))
    _run(v, 20.0)
    assert v.pos_ned == pytest.approx((-5.0, 5.0, -15.0), abs=0.3)


def test_fence_ceiling_stops_a_climb():
    v = _vehicle(spawn_agl_m=20.0)
    v.params.set("FENCE_ALT_MAX", 30.0)
    v._set_mode(GUIDED)
    _run(v, 15.0, lambda v: _setpoint(v, 0.0, 0.0, -3.0))
    assert 27.0 < -v.pos_ned[2] <= 28.3 and abs(v.vel_ned[2]) < 0.2
    assert v.fence_breached


def test_auto_disarm_on_the_ground_and_arming_refused_in_rtl():
    v = _vehicle(ready_after_s=0.0)
    v.params.set("DISARM_DELAY", 2)
    v._set_mode(GUIDED)
    assert v._arm(True, False)[0] == mavlink.MAV_RESULT_ACCEPTED
    _run(v, 1.5)
    assert v.armed
    _run(v, 1.0)
    assert not v.armed
    v._set_mode(sv.RTL)
    assert v._arm(True, False)[0] == mavlink.MAV_RESULT_FAILED
    assert v._arm(True, True)[0] == mavlink.MAV_RESULT_ACCEPTED  # forced


class FakeWall:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def test_link_timeouts_need_silence_on_both_clocks():
    wall = FakeWall()
    v = _vehicle(wall=wall, spawn_agl_m=20.0)
    v._set_mode(GUIDED)
    v.params.set("GUID_TIMEOUT", 1.0)
    v.params.set("FS_GCS_TIMEOUT", 2.0)
    hb = _gcs.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    v.handle_datagram(hb.pack(_gcs), ("127.0.0.1", 9))
    _setpoint(v, 3.0, 0.0, 0.0)
    _run(v, 5.0)  # 5 s of sim time, no wall time: the client is slow, not gone
    assert v.guid.kind == "velocity" and v.mode == GUIDED
    wall.t += 1.5  # now silent on both clocks for > GUID_TIMEOUT, < FS_GCS_TIMEOUT
    _run(v, 0.1)
    assert v.guid.kind == "hold" and v.guid.timed_out and v.mode == GUIDED
    wall.t += 1.0
    _run(v, 0.1)
    assert v.mode == sv.RTL and v.gcs_failsafe
