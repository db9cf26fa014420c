"""The issue's flight check: a pymavlink script connects, reads the parameter list, switches to
GUIDED, arms, takes off to 30 m, flies 5 m/s north for 10 s, and lands; the reported position
and altitude must agree with the physics.

Tolerances (stated): altitude after takeoff 30 ± 1.0 m; after 10 s at 5 m/s north the vehicle
has moved 50 m minus the acceleration lag (measured ~2 m), accepted in [44, 53] m, with east
drift < 1 m and altitude held to ± 1.0 m; LOCAL_POSITION_NED and GLOBAL_POSITION_INT agree to
0.3 m; the velocity reported at the end of the leg is 5 ± 0.3 m/s.
"""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink
from sitl_helpers import VehicleProcess, arm, command, connect, recv, set_mode, velocity_setpoint

GUIDED, LAND = 4, 9
HOME = (47.397742, 8.545594, 488.0)
R_NORTH_M = 6_359_000.0  # meridian radius near 47.4° N, good to 0.1 %


def same_instant(conn):
    """A LOCAL_POSITION_NED and a GLOBAL_POSITION_INT with the same time_boot_ms."""
    latest = {}
    for _ in range(50):
        m = recv(conn, ["LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"], 2.0)
        latest[m.get_type()] = m
        if len(latest) == 2 and len({x.time_boot_ms for x in latest.values()}) == 1:
            return latest["LOCAL_POSITION_NED"], latest["GLOBAL_POSITION_INT"]
    raise AssertionError("local and global positions never reported for the same instant")


@pytest.fixture
def vehicle():
    v = VehicleProcess("--home", "{},{},{}".format(*HOME), speedup=5.0)
    yield v
    v.stop()


def test_connect_params_guided_arm_takeoff_fly_north_land(vehicle):
    conn = connect(vehicle.port)
    hb = conn.messages["HEARTBEAT"]
    assert hb.type == mavlink.MAV_TYPE_QUADROTOR
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert conn.target_system == 1

    # Parameter list: every index arrives once, param_count consistent.
    conn.mav.param_request_list_send(1, 1)
    seen = {}
    while True:
        m = recv(conn, "PARAM_VALUE", 3.0)
        if m is None:
            break
        seen[m.param_index] = (m.param_id, m.param_value, m.param_count)
        if len(seen) == m.param_count:
            break
    count = next(iter(seen.values()))[2]
    assert count >= 10 and sorted(seen) == list(range(count))
    names = {v[0] for v in seen.values()}
    assert {"SYSID_THISMAV", "GUID_TIMEOUT", "FS_GCS_TIMEOUT", "FENCE_ENABLE"} <= names

    ack = set_mode(conn, GUIDED)
    assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
    ack = arm(conn)  # retried until the vehicle is ready (home, fix)
    assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert recv(
        conn, "HEARTBEAT", 3, cond=lambda m: m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    )
    ack = command(conn, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 30.0)
    assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED

    # Climb: wait for 30 m (relative_alt in mm) and the takeoff to settle.
    up = recv(conn, "GLOBAL_POSITION_INT", 30.0, cond=lambda m: m.relative_alt > 29_500)
    assert up is not None, "never reached 29.5 m"
    t_settle = up.time_boot_ms + 3000
    g0 = recv(conn, "GLOBAL_POSITION_INT", 10.0, cond=lambda m: m.time_boot_ms >= t_settle)
    assert abs(g0.relative_alt / 1000 - 30.0) < 1.0
    l0 = recv(conn, "LOCAL_POSITION_NED", 5.0)
    state = recv(conn, "EXTENDED_SYS_STATE", 5.0)
    assert state.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR

    # 5 m/s north for 10 s of vehicle time, a setpoint on every position message (10 Hz).
    t_start = l0.time_boot_ms
    last = l0
    while last.time_boot_ms < t_start + 10_000:
        velocity_setpoint(conn, 5.0, 0.0, 0.0)
        m = recv(conn, "LOCAL_POSITION_NED", 2.0)
        assert m is not None
        last = m
    moved_n = last.x - l0.x
    assert 44.0 <= moved_n <= 53.0, moved_n
    assert abs(last.y - l0.y) < 1.0
    assert abs(-last.z - 30.0) < 1.0
    assert abs(last.vx - 5.0) < 0.3
    # Geodetic and local reports of the same instant agree (local origin = home).
    loc, glob = same_instant(conn)
    velocity_setpoint(conn, 5.0, 0.0, 0.0)
    north_geo = math.radians(glob.lat / 1e7 - HOME[0]) * R_NORTH_M
    east_geo = math.radians(glob.lon / 1e7 - HOME[1]) * R_NORTH_M * math.cos(math.radians(HOME[0]))
    assert abs(north_geo - loc.x) < 0.3 + 0.001 * abs(loc.x)
    assert abs(east_geo - loc.y) < 0.3
    assert abs(glob.relative_alt / 1000 + loc.z) < 0.05
    assert abs(glob.alt / 1000 - HOME[2] + loc.z) < 0.05
    assert abs(glob.vx / 100 - loc.vx) < 0.02

    # Land: descends, touches down, disarms by itself.
    ack = command(conn, mavlink.MAV_CMD_NAV_LAND)
    assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
    hb = recv(
        conn, "HEARTBEAT", 60.0, cond=lambda m: not m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    )
    assert hb is not None, "did not land and disarm"
    assert hb.custom_mode == LAND
    g2 = recv(conn, "GLOBAL_POSITION_INT", 3.0)
    assert abs(g2.relative_alt) < 300  # on the ground, mm
    state = recv(conn, "EXTENDED_SYS_STATE", 5.0)
    assert state.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    conn.close()
