"""Failsafes: setpoint stream stops → hold; GCS link lost → RTL (and land); fence → hold at the
edge; disarm refused in the air; bad setpoints refused and counted. Vehicles spawn armed and
hovering at 20 m (the launcher's airborne spawn) to skip the takeoff."""

from __future__ import annotations

import math
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink
from sitl_helpers import (
    VehicleProcess,
    arm,
    command,
    connect,
    latest,
    recv,
    set_mode,
    velocity_setpoint,
)

from sitl.geo import GeoOrigin

GUIDED, LOITER, RTL, LAND = 4, 5, 6, 9
HOME = GeoOrigin(47.397742, 8.545594, 488.0)


def _param_set(conn, name: str, value: float) -> None:
    conn.mav.param_set_send(1, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32)
    m = recv(conn, "PARAM_VALUE", 3.0, cond=lambda m: m.param_id == name)
    assert m is not None and m.param_value == pytest.approx(value)


@pytest.fixture
def airborne(request):
    extra = getattr(request, "param", ())
    v = VehicleProcess("--spawn-agl-m", "20", *extra, speedup=4.0)
    conn = connect(v.port)
    yield v, conn
    conn.close()
    v.stop()


def _settled(conn, wall_s: float = 1.0):
    """The freshest LOCAL_POSITION_NED after waiting `wall_s` (older queued ones dropped)."""
    time.sleep(wall_s)
    return latest(conn, "LOCAL_POSITION_NED")


def test_disarm_refused_in_air_then_setpoint_timeout_holds(airborne):
    v, conn = airborne
    hb = recv(conn, "HEARTBEAT", 3.0)
    assert hb.custom_mode == LOITER and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    ack = command(conn, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    assert ack.result == mavlink.MAV_RESULT_FAILED
    assert recv(conn, "HEARTBEAT", 3.0).base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    _param_set(conn, "GUID_TIMEOUT", 0.5)
    assert set_mode(conn, GUIDED).result == mavlink.MAV_RESULT_ACCEPTED
    start = recv(conn, "LOCAL_POSITION_NED", 2.0)
    while True:  # 4 m/s east for 3 s of vehicle time
        velocity_setpoint(conn, 0.0, 4.0, 0.0)
        m = recv(conn, "LOCAL_POSITION_NED", 2.0)
        if m.time_boot_ms - start.time_boot_ms >= 3000:
            break
    assert m.vy > 3.5
    # Stop streaming: within GUID_TIMEOUT (0.5 s on both clocks) the vehicle brakes and holds.
    assert recv(conn, "STATUSTEXT", 5.0, cond=lambda s: "timeout" in s.text) is not None
    a = _settled(conn, 1.5)
    b = _settled(conn, 1.0)
    assert abs(b.vy) < 0.3 and abs(b.vx) < 0.3
    assert math.hypot(b.x - a.x, b.y - a.y) < 0.5
    assert b.y - start.y > 10.0  # it flew, then held where it stopped (no return to start)
    assert recv(conn, "HEARTBEAT", 3.0).custom_mode == GUIDED
    assert abs(-b.z - 20.0) < 1.0


def test_gcs_link_lost_rtl_then_lands_and_disarms(airborne):
    v, conn = airborne
    _param_set(conn, "FS_GCS_TIMEOUT", 1.0)
    assert set_mode(conn, GUIDED).result == mavlink.MAV_RESULT_ACCEPTED
    # Go silent: no GCS heartbeats from here on.
    hb = recv(conn, "HEARTBEAT", 10.0, cond=lambda m: m.custom_mode == RTL, heartbeat=False)
    assert hb is not None, "no RTL after the GCS link went silent"
    assert hb.system_status == mavlink.MAV_STATE_CRITICAL
    hb = recv(
        conn,
        "HEARTBEAT",
        40.0,
        heartbeat=False,
        cond=lambda m: not m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED,
    )
    assert hb is not None, "RTL did not land and disarm"
    g = recv(conn, "GLOBAL_POSITION_INT", 3.0, heartbeat=False)
    assert abs(g.relative_alt) < 300
    n, e, _ = HOME.to_ned_m(g.lat / 1e7, g.lon / 1e7, 488.0)
    assert math.hypot(n, e) < 2.0


_EDGE_E_M = 15.0  # home is 15 m west of the fence's east edge
_corner = HOME.to_geodetic(-100.0, -(200.0 - _EDGE_E_M), 0.0)


@pytest.mark.parametrize(
    "airborne", [("--fence", f"{_corner[0]!r},{_corner[1]!r},200,200")], indirect=True
)
def test_fence_holds_at_the_edge(airborne):
    v, conn = airborne
    assert set_mode(conn, GUIDED).result == mavlink.MAV_RESULT_ACCEPTED
    start = recv(conn, "LOCAL_POSITION_NED", 2.0)
    breach = None
    while True:  # 6 m/s east for 10 s would be 60 m: the fence is 15 m away
        velocity_setpoint(conn, 0.0, 6.0, 0.0)
        m = conn.recv_match(type=["LOCAL_POSITION_NED", "STATUSTEXT"], blocking=True, timeout=2.0)
        if m.get_type() == "STATUSTEXT":
            breach = breach or ("Fence" in m.text)
            continue
        if m.time_boot_ms - start.time_boot_ms >= 10_000:
            break
    assert breach, "no fence STATUSTEXT"
    margin = 2.0
    assert _EDGE_E_M - margin - 1.5 <= m.y <= _EDGE_E_M + 0.5, m.y
    assert abs(m.vy) < 0.5
    assert abs(-m.z - 20.0) < 1.5


def test_bad_setpoints_refused_counted_and_ignored(airborne):
    v, conn = airborne
    assert set_mode(conn, GUIDED).result == mavlink.MAV_RESULT_ACCEPTED
    before = recv(conn, "SYS_STATUS", 3.0).errors_count1
    start = _settled(conn, 0.5)
    for _ in range(5):
        velocity_setpoint(conn, float("nan"), 0.0, 0.0)
        velocity_setpoint(conn, 30.0, 0.0, 0.0)  # beyond v_max = 25 m/s
        velocity_setpoint(conn, 0.0, float("inf"), 0.0)
        time.sleep(0.1)
    st = recv(conn, "SYS_STATUS", 4.0, cond=lambda m: m.errors_count1 >= before + 15)
    assert st is not None
    end = _settled(conn, 1.0)
    assert math.hypot(end.x - start.x, end.y - start.y) < 0.5 and abs(end.vx) < 0.2


def test_takeoff_refused_while_airborne_and_setpoints_still_fly(airborne):
    """As ArduCopter (`Mode::do_user_takeoff`): a takeoff while flying is MAV_RESULT_FAILED and
    changes nothing — the vehicle holds 20 m and velocity setpoints keep flying it."""
    v, conn = airborne
    assert set_mode(conn, GUIDED).result == mavlink.MAV_RESULT_ACCEPTED
    ack = command(conn, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0)
    assert ack is not None and ack.result == mavlink.MAV_RESULT_FAILED
    start = latest(conn, "LOCAL_POSITION_NED")
    while True:  # 4 m/s north for 2 s of vehicle time
        velocity_setpoint(conn, 4.0, 0.0, 0.0)
        m = recv(conn, "LOCAL_POSITION_NED", 2.0)
        if m.time_boot_ms - start.time_boot_ms >= 2000:
            break
    assert m.vx > 3.5 and m.x - start.x > 4.0
    assert abs(-m.z - 20.0) < 1.0  # no descent toward the 5 m "takeoff altitude"


def test_velocity_setpoints_take_over_a_takeoff_in_progress():
    """A takeoff from the ground to 30 m is accepted; once airborne, a velocity setpoint takes
    over (ArduCopter's GUIDED sub-mode switch): the vehicle moves north and stops climbing
    toward 30 m."""
    v = VehicleProcess(speedup=4.0)
    conn = connect(v.port)
    try:
        assert set_mode(conn, GUIDED).result == mavlink.MAV_RESULT_ACCEPTED
        assert arm(conn).result == 0
        ack = command(conn, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 30.0)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        up = recv(conn, "LOCAL_POSITION_NED", 20.0, cond=lambda m: -m.z > 5.0)
        assert up is not None, "never left the ground"
        while True:  # 3 m/s north, no climb, for 3 s of vehicle time
            velocity_setpoint(conn, 3.0, 0.0, 0.0)
            m = recv(conn, "LOCAL_POSITION_NED", 2.0)
            if m.time_boot_ms - up.time_boot_ms >= 3000:
                break
        assert m.vx > 2.5 and m.x - up.x > 3.0
        assert -m.z < 20.0 and abs(m.vz) < 1.0  # climb stopped well short of 30 m
    finally:
        conn.close()
        v.stop()
