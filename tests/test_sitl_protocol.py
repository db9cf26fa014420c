"""What a ground station or SDK expects from an autopilot, against one vehicle on the ground."""

from __future__ import annotations

import time

import pytest
from pymavlink.dialects.v20 import common as mavlink
from sitl_helpers import (
    STREAMED,
    VehicleProcess,
    command,
    connect,
    gcs_heartbeat,
    recv,
    set_mode,
)

GUIDED, LOITER, RTL, LAND = 4, 5, 6, 9


@pytest.fixture(scope="module")
def link():
    v = VehicleProcess(speedup=2.0)
    conn = connect(v.port)
    yield v, conn
    conn.close()
    v.stop()


def test_a_stock_vehicle_streams_nothing_unasked_and_is_not_ready_at_boot():
    """As ArduCopter with its stream rates at 0: HEARTBEAT only until asked; its groups carry
    neither EXTENDED_SYS_STATE nor HOME_POSITION; arming is refused until home and fix."""
    v = VehicleProcess(speedup=1.0)
    conn = connect(v.port, ask=False)
    try:
        got = set()
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            m = recv(conn, list(STREAMED) + ["HEARTBEAT"], 0.3)
            if m is not None:
                got.add(m.get_type())
        assert got == {"HEARTBEAT"}
        ack = command(conn, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result == mavlink.MAV_RESULT_FAILED
        conn.mav.request_data_stream_send(1, 1, mavlink.MAV_DATA_STREAM_ALL, 4, 1)
        gps = recv(conn, "GPS_RAW_INT", 1.0)
        assert gps.fix_type < mavlink.GPS_FIX_TYPE_3D_FIX  # not ready yet (4 s after boot)
        st = recv(conn, "SYS_STATUS", 1.0)
        assert not st.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK
        got = set()
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            m = recv(conn, list(STREAMED), 0.3)
            if m is not None:
                got.add(m.get_type())
        assert "GLOBAL_POSITION_INT" in got and "SYS_STATUS" in got
        assert not got & {"EXTENDED_SYS_STATE", "HOME_POSITION"}
        gps = recv(conn, "GPS_RAW_INT", 6.0, cond=lambda m: m.fix_type >= 3)
        assert gps is not None  # ready after a few seconds
        assert command(conn, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
    finally:
        conn.close()
        v.stop()


def _rate_hz(conn, mtype: str, wall_s: float = 1.5) -> float:
    """Messages per second of vehicle time (time_boot_ms), measured over `wall_s`."""
    stamps = []
    end = time.monotonic() + wall_s
    while time.monotonic() < end:
        m = recv(conn, mtype, 1.0)
        if m is not None:
            stamps.append(m.time_boot_ms)
    assert len(stamps) >= 3
    return (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1000.0)


def test_heartbeat_identity_and_rate(link):
    v, conn = link
    hbs = []
    t_end = time.monotonic() + 2.0
    while time.monotonic() < t_end:
        m = recv(conn, "HEARTBEAT", 2.0)
        if m is not None and m.get_srcSystem() == 1:
            hbs.append((time.monotonic(), m))
    m = hbs[-1][1]
    assert (m.get_srcSystem(), m.get_srcComponent()) == (1, 1)
    assert (
        m.type == mavlink.MAV_TYPE_QUADROTOR and m.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    )
    assert m.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert m.system_status == mavlink.MAV_STATE_STANDBY and m.mavlink_version == 3
    assert m.get_header().incompat_flags == 0 and m._msgbuf[0] == 253  # MAVLink 2 on the wire
    # 1 Hz of vehicle time = 2 Hz of wall time at speed-up 2.
    assert 2 <= len(hbs) <= 6


def test_autopilot_version_both_ways(link):
    v, conn = link
    ack = command(conn, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    av = recv(conn, "AUTOPILOT_VERSION", 2.0)
    caps = av.capabilities
    for bit in (
        mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2,
        mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
        mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT,
        mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT,
        mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED,
    ):
        assert caps & bit
    ack = command(conn, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert recv(conn, "AUTOPILOT_VERSION", 2.0).capabilities == caps


def test_unknown_command_unsupported_and_command_int(link):
    v, conn = link
    ack = command(conn, 31999)  # no such MAV_CMD
    assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED
    conn.mav.command_int_send(
        1,
        1,
        0,
        mavlink.MAV_CMD_REQUEST_MESSAGE,
        0,
        0,
        mavlink.MAVLINK_MSG_ID_HOME_POSITION,
        0,
        0,
        0,
        0,
        0,
        0,
    )
    ack = recv(
        conn, "COMMAND_ACK", 2.0, cond=lambda m: m.command == mavlink.MAV_CMD_REQUEST_MESSAGE
    )
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    home = recv(conn, "HOME_POSITION", 2.0)
    assert abs(home.latitude / 1e7 - 47.397742) < 1e-6 and abs(home.altitude / 1000 - 488.0) < 0.01


def test_modes_set_mode_and_do_set_mode(link):
    v, conn = link
    conn.mav.set_mode_send(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, LOITER)
    ack = recv(conn, "COMMAND_ACK", 2.0, cond=lambda m: m.command == mavlink.MAV_CMD_DO_SET_MODE)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert recv(conn, "HEARTBEAT", 3.0, cond=lambda m: m.custom_mode == LOITER)
    assert set_mode(conn, 0).result == mavlink.MAV_RESULT_DENIED  # STABILIZE needs sticks
    assert set_mode(conn, 99).result == mavlink.MAV_RESULT_UNSUPPORTED
    assert set_mode(conn, RTL).result == mavlink.MAV_RESULT_ACCEPTED
    # ArduCopter refuses to arm in RTL.
    ack = command(conn, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == mavlink.MAV_RESULT_FAILED
    assert recv(conn, "STATUSTEXT", 2.0, cond=lambda m: "not armable" in m.text)
    assert set_mode(conn, GUIDED).result == mavlink.MAV_RESULT_ACCEPTED
    hb = recv(conn, "HEARTBEAT", 3.0, cond=lambda m: m.custom_mode == GUIDED)
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    # Takeoff while disarmed is refused; so is an altitude out of range.
    assert (
        command(conn, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10).result
        == mavlink.MAV_RESULT_FAILED
    )
    assert (
        command(conn, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, float("nan")).result
        == mavlink.MAV_RESULT_DENIED
    )


def test_telemetry_set_and_default_rates(link):
    v, conn = link
    wanted = set(STREAMED)
    seen = set()
    end = time.monotonic() + 3.0
    while time.monotonic() < end and seen != wanted:
        m = recv(conn, list(wanted), 1.0)
        if m is not None:
            seen.add(m.get_type())
    assert seen == wanted
    st = recv(conn, "SYS_STATUS", 2.0)
    assert st.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_SENSOR_GPS
    assert st.onboard_control_sensors_present & mavlink.MAV_SYS_STATUS_PREARM_CHECK
    assert recv(conn, "EXTENDED_SYS_STATE", 2.0).landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    assert recv(conn, "GPS_RAW_INT", 2.0).fix_type == mavlink.GPS_FIX_TYPE_3D_FIX
    assert _rate_hz(conn, "GLOBAL_POSITION_INT") == pytest.approx(10.0, rel=0.15)
    assert _rate_hz(conn, "LOCAL_POSITION_NED") == pytest.approx(10.0, rel=0.15)


def test_message_interval_set_get_and_data_stream(link):
    v, conn = link
    gpi = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
    ack = command(conn, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, 40_000)  # 25 Hz
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert _rate_hz(conn, "GLOBAL_POSITION_INT") == pytest.approx(25.0, rel=0.15)
    command(conn, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, gpi)
    mi = recv(conn, "MESSAGE_INTERVAL", 2.0, cond=lambda m: m.message_id == gpi)
    assert mi.interval_us == 40_000
    assert (
        command(conn, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, 10).result
        == mavlink.MAV_RESULT_DENIED
    )
    assert (
        command(conn, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 12345, 1e5).result
        == mavlink.MAV_RESULT_UNSUPPORTED
    )
    assert (
        command(conn, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, -1).result
        == mavlink.MAV_RESULT_ACCEPTED
    )
    time.sleep(0.3)
    conn.recv_match(type="GLOBAL_POSITION_INT", blocking=False)
    while conn.recv_match(blocking=False) is not None:
        pass
    assert recv(conn, "GLOBAL_POSITION_INT", 1.0) is None
    assert (
        command(conn, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, 0).result
        == mavlink.MAV_RESULT_ACCEPTED
    )
    assert _rate_hz(conn, "GLOBAL_POSITION_INT") == pytest.approx(10.0, rel=0.15)
    # The older REQUEST_DATA_STREAM: attitude (EXTRA1) at 20 Hz, then back to 10.
    conn.mav.request_data_stream_send(1, 1, mavlink.MAV_DATA_STREAM_EXTRA1, 20, 1)
    assert _rate_hz(conn, "ATTITUDE") == pytest.approx(20.0, rel=0.15)
    conn.mav.request_data_stream_send(1, 1, mavlink.MAV_DATA_STREAM_EXTRA1, 10, 1)


def _param(conn, name: str):
    conn.mav.param_request_read_send(1, 1, name.encode(), -1)
    return recv(conn, "PARAM_VALUE", 2.0, cond=lambda m: m.param_id == name)


def test_parameter_read_set_and_refusals(link):
    v, conn = link
    p = _param(conn, "GUID_TIMEOUT")
    assert p.param_value == pytest.approx(3.0) and p.param_type == mavlink.MAV_PARAM_TYPE_REAL32
    conn.mav.param_request_read_send(1, 1, b"", p.param_index)
    assert (
        recv(conn, "PARAM_VALUE", 2.0, cond=lambda m: m.param_index == p.param_index).param_id
        == "GUID_TIMEOUT"
    )
    conn.mav.param_set_send(1, 1, b"GUID_TIMEOUT", 1.5, mavlink.MAV_PARAM_TYPE_REAL32)
    assert (
        recv(conn, "PARAM_VALUE", 2.0, cond=lambda m: m.param_id == "GUID_TIMEOUT").param_value
        == 1.5
    )
    # Out of range, read-only and NaN: refused; the answer carries the value still in force.
    conn.mav.param_set_send(1, 1, b"GUID_TIMEOUT", 99.0, mavlink.MAV_PARAM_TYPE_REAL32)
    assert (
        recv(conn, "PARAM_VALUE", 2.0, cond=lambda m: m.param_id == "GUID_TIMEOUT").param_value
        == 1.5
    )
    conn.mav.param_set_send(1, 1, b"SYSID_THISMAV", 7, mavlink.MAV_PARAM_TYPE_INT32)
    assert (
        recv(conn, "PARAM_VALUE", 2.0, cond=lambda m: m.param_id == "SYSID_THISMAV").param_value
        == 1
    )
    conn.mav.param_set_send(1, 1, b"GUID_TIMEOUT", float("nan"), mavlink.MAV_PARAM_TYPE_REAL32)
    assert (
        recv(conn, "PARAM_VALUE", 2.0, cond=lambda m: m.param_id == "GUID_TIMEOUT").param_value
        == 1.5
    )
    conn.mav.param_set_send(1, 1, b"NO_SUCH_PARAM", 1.0, mavlink.MAV_PARAM_TYPE_REAL32)
    assert recv(conn, "PARAM_VALUE", 1.0, cond=lambda m: m.param_id == "NO_SUCH_PARAM") is None
    conn.mav.param_set_send(1, 1, b"GUID_TIMEOUT", 3.0, mavlink.MAV_PARAM_TYPE_REAL32)
    assert (
        recv(conn, "PARAM_VALUE", 2.0, cond=lambda m: m.param_id == "GUID_TIMEOUT").param_value
        == 3.0
    )


def test_mission_protocol_count_upload_download_clear(link):
    v, conn = link
    conn.mav.mission_request_list_send(1, 1, mavlink.MAV_MISSION_TYPE_MISSION)
    assert recv(conn, "MISSION_COUNT", 2.0).count == 0
    conn.mav.mission_request_list_send(1, 1, mavlink.MAV_MISSION_TYPE_FENCE)
    mc = recv(conn, "MISSION_COUNT", 2.0)
    assert mc.count == 0 and mc.mission_type == mavlink.MAV_MISSION_TYPE_FENCE
    # Upload two waypoints.
    conn.mav.mission_count_send(1, 1, 2, mavlink.MAV_MISSION_TYPE_MISSION)
    for seq in range(2):
        req = recv(conn, "MISSION_REQUEST_INT", 2.0)
        assert req.seq == seq
        conn.mav.mission_item_int_send(
            1,
            1,
            seq,
            mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            mavlink.MAV_CMD_NAV_WAYPOINT,
            0,
            1,
            0,
            0,
            0,
            0,
            473977420 + seq * 1000,
            85455940,
            20.0,
            mavlink.MAV_MISSION_TYPE_MISSION,
        )
    assert recv(conn, "MISSION_ACK", 2.0).type == mavlink.MAV_MISSION_ACCEPTED
    conn.mav.mission_request_list_send(1, 1, mavlink.MAV_MISSION_TYPE_MISSION)
    assert recv(conn, "MISSION_COUNT", 2.0).count == 2
    conn.mav.mission_request_int_send(1, 1, 1, mavlink.MAV_MISSION_TYPE_MISSION)
    item = recv(conn, "MISSION_ITEM_INT", 2.0)
    assert item.seq == 1 and item.x == 473978420 and item.z == 20.0
    conn.mav.mission_clear_all_send(1, 1, mavlink.MAV_MISSION_TYPE_MISSION)
    assert recv(conn, "MISSION_ACK", 2.0).type == mavlink.MAV_MISSION_ACCEPTED
    conn.mav.mission_request_list_send(1, 1, mavlink.MAV_MISSION_TYPE_MISSION)
    assert recv(conn, "MISSION_COUNT", 2.0).count == 0


def test_other_sysid_is_ignored_and_counted(link):
    v, conn = link
    before = recv(conn, "SYS_STATUS", 3.0).errors_count2
    conn.mav.command_long_send(7, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    conn.mav.command_long_send(1, 42, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    assert recv(conn, "COMMAND_ACK", 1.0) is None
    after = recv(conn, "SYS_STATUS", 3.0, cond=lambda m: m.errors_count2 >= before + 2)
    assert after is not None
    assert not recv(conn, "HEARTBEAT", 2.0).base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def test_timesync(link):
    v, conn = link
    conn.mav.timesync_send(0, 123456789)
    ts = recv(conn, "TIMESYNC", 2.0, cond=lambda m: m.ts1 == 123456789)
    assert ts.tc1 > 0
    gcs_heartbeat(conn)


def _spoofer(port: int, sysid: int):
    """A raw MAVLink 2 sender with its own socket (so its own source address)."""
    from pymavlink import mavutil

    src = f"udpout:127.0.0.1:{port}"
    return mavutil.mavlink_connection(src, source_system=sysid, source_component=190)


def test_a_mission_upload_belongs_to_the_sender_that_started_it(link):
    v, conn = link
    conn.mav.mission_count_send(1, 1, 1, mavlink.MAV_MISSION_TYPE_MISSION)
    assert recv(conn, "MISSION_REQUEST_INT", 2.0).seq == 0
    spoof = _spoofer(v.port, 66)
    args = (
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        mavlink.MAV_CMD_NAV_WAYPOINT,
        0,
        1,
        0,
        0,
        0,
        0,
    )
    spoof.mav.mission_item_int_send(1, 1, 0, *args, 111, 222, 5.0, 0)  # injected item: ignored
    time.sleep(0.3)
    conn.mav.mission_item_int_send(1, 1, 0, *args, 473977420, 85455940, 20.0, 0)
    assert recv(conn, "MISSION_ACK", 2.0).type == mavlink.MAV_MISSION_ACCEPTED
    conn.mav.mission_request_int_send(1, 1, 0, mavlink.MAV_MISSION_TYPE_MISSION)
    item = recv(conn, "MISSION_ITEM_INT", 2.0)
    assert item.x == 473977420 and item.z == 20.0
    conn.mav.mission_clear_all_send(1, 1, mavlink.MAV_MISSION_TYPE_MISSION)
    assert recv(conn, "MISSION_ACK", 2.0).type == mavlink.MAV_MISSION_ACCEPTED
    spoof.close()


def test_parameter_list_is_rate_limited_per_sender(link):
    v, conn = link
    time.sleep(1.1)  # no earlier list inside the period
    conn.mav.param_request_list_send(1, 1)
    conn.mav.param_request_list_send(1, 1)  # at once again: refused (no second flood)
    seen, count = [], None
    end = time.monotonic() + 0.8
    while time.monotonic() < end:
        m = recv(conn, "PARAM_VALUE", 0.2)
        if m is not None:
            seen.append(m.param_index)
            count = m.param_count
    assert count is not None and count >= 10
    assert sorted(seen) == list(range(count)), "one full list, not two"


def test_foreign_traffic_does_not_push_the_ground_station_out_of_the_peer_table(link):
    """Twenty spoofed sources, each addressing another system: none becomes a peer, so the real
    ground station, silent meanwhile, still gets its telemetry."""
    v, conn = link
    spoofers = [_spoofer(v.port, 100 + k) for k in range(20)]
    for s in spoofers:
        s.mav.command_long_send(7, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    time.sleep(0.3)
    while conn.recv_match(blocking=False) is not None:
        pass  # what was sent before the spoofing
    got = recv(conn, "HEARTBEAT", 2.5, heartbeat=False)
    assert got is not None, "the ground station was dropped from the peer table"
    for s in spoofers:
        s.close()
