"""MAVLink 2 signing on the vehicle link (`sitl.signing`), over real UDP with pymavlink.

A vehicle launched with `--signing-key` (or given one by SETUP_SIGNING) flies for whoever holds
the key and refuses — and counts, in SYS_STATUS errors_count4 — everything a stranger sends:
mode changes, a disarm, PARAM_SET, a mission upload, unsigned or signed with another key.
"""

from __future__ import annotations

import os
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink
from sitl_helpers import VehicleProcess, ask_for_telemetry, gcs_heartbeat, latest, recv

GUIDED, LAND = 4, 9


@pytest.fixture(autouse=True)
def _mavlink2(monkeypatch):
    """pymavlink's MAVLink 2 (only MAVLink 2 frames can be signed), for these tests only."""
    monkeypatch.setenv("MAVLINK20", "1")
    yield
    monkeypatch.delenv("MAVLINK20")
    mavutil.set_dialect("common")  # back to what the other tests' links get


def _link(port: int, key: bytes | None, sysid: int):
    conn = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{port}", source_system=sysid, source_component=190, dialect="common"
    )
    if key is not None:
        conn.setup_signing(key, sign_outgoing=True)
    return conn


def _heard(conn, timeout_s: float) -> bool:
    """Whether the vehicle answers this link's heartbeats within `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        gcs_heartbeat(conn)
        if conn.wait_heartbeat(timeout=0.3) is not None:
            return True
    return False


def _command(conn, cmd: int, *params: float, timeout_s: float = 3.0):
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(1, 1, cmd, 0, *p)
    return recv(conn, "COMMAND_ACK", timeout_s, cond=lambda m: m.command == cmd)


def _param(conn, name: str) -> float:
    conn.mav.param_request_read_send(1, 1, name.encode(), -1)
    m = recv(conn, "PARAM_VALUE", 3.0, cond=lambda m: m.param_id == name)
    assert m is not None, name
    return m.param_value


def _stranger_tries_everything(conn) -> int:
    """Mode LAND, a forced disarm, PARAM_SET, a mission upload: returns the frames sent."""
    gcs_heartbeat(conn)
    p = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    conn.mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, p, LAND, 0, 0, 0, 0, 0)
    conn.mav.command_long_send(
        1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0
    )
    conn.mav.set_mode_send(1, p, LAND)
    conn.mav.param_set_send(1, 1, b"ANGLE_MAX", 1000.0, mavlink.MAV_PARAM_TYPE_REAL32)
    conn.mav.mission_count_send(1, 1, 3, 0)
    return 6


def test_pymavlink_flies_a_signed_vehicle_and_a_strangers_commands_are_refused(tmp_path):
    key = os.urandom(32)
    (tmp_path / "key").write_bytes(key)
    v = VehicleProcess("--signing-key", str(tmp_path / "key"))
    owner = _link(v.port, key, 255)
    strangers = [_link(v.port, None, 77), _link(v.port, os.urandom(32), 78)]
    try:
        assert v.ready_line.endswith("signed)"), v.ready_line
        assert _heard(owner, 10.0)
        owner.target_system = 1
        ask_for_telemetry(owner)
        angle_max = _param(owner, "ANGLE_MAX")
        assert _command(owner, mavlink.MAV_CMD_DO_SET_MODE, 1, GUIDED).result == 0
        for _ in range(40):  # until the vehicle is ready to arm (position, home)
            ack = _command(owner, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            if ack is not None and ack.result == 0:
                break
            time.sleep(0.25)
        assert ack is not None and ack.result == 0
        ack = _command(owner, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5)
        assert ack is not None and ack.result == 0
        up = recv(owner, "GLOBAL_POSITION_INT", 30.0, cond=lambda m: m.relative_alt > 4500)
        assert up is not None  # flown by the key's holder
        before = latest(owner, "SYS_STATUS").errors_count4
        sent = 0
        for s in strangers:
            assert not _heard(s, 1.0)  # a stranger is not even answered
            sent += _stranger_tries_everything(s)
        assert recv(strangers[0], "COMMAND_ACK", 1.0) is None
        time.sleep(0.5)
        hb = latest(owner, "HEARTBEAT")
        assert hb.custom_mode == GUIDED and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        assert _param(owner, "ANGLE_MAX") == angle_max
        owner.mav.mission_request_list_send(1, 1, 0)
        count = recv(owner, "MISSION_COUNT", 3.0)
        assert count is not None and count.count == 0
        refused = latest(owner, "SYS_STATUS").errors_count4 - before
        assert refused >= sent + 2  # every frame of theirs (and their heartbeats) counted
    finally:
        for c in (owner, *strangers):
            c.close()
        v.stop()


def test_setup_signing_turns_signing_on_and_only_the_key_turns_it_off():
    v = VehicleProcess()
    key = os.urandom(32)
    owner = _link(v.port, None, 255)
    try:
        assert v.ready_line.endswith("unsigned)"), v.ready_line
        assert _heard(owner, 10.0)  # a bare vehicle: unsigned, as a stock autopilot
        owner.mav.setup_signing_send(1, 1, key, int((time.time() - 1_420_070_400) * 1e5))
        assert recv(owner, "STATUSTEXT", 3.0, cond=lambda m: "Signing: on" in m.text)
        assert _command(owner, mavlink.MAV_CMD_DO_SET_MODE, 1, GUIDED) is None  # unsigned now
        owner.setup_signing(key, sign_outgoing=True)
        assert _command(owner, mavlink.MAV_CMD_DO_SET_MODE, 1, GUIDED).result == 0
        stranger = _link(v.port, None, 77)
        stranger.mav.setup_signing_send(1, 1, bytes(32), 0)  # an unsigned "signing off"
        time.sleep(0.3)
        stranger.close()
        assert _command(owner, mavlink.MAV_CMD_DO_SET_MODE, 1, GUIDED).result == 0
        owner.mav.setup_signing_send(1, 1, bytes(32), 0)  # the key's holder switches it off
        owner.disable_signing()  # the answer comes unsigned
        assert recv(owner, "STATUSTEXT", 3.0, cond=lambda m: "Signing: off" in m.text)
        plain = _link(v.port, None, 76)
        assert _heard(plain, 5.0)
        plain.close()
    finally:
        owner.close()
        v.stop()
