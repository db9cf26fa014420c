"""`--autopilot px4`: PX4's mode encoding and mode rules.

Sans-IO checks (no UDP, no JSBSim) of the custom_mode packing with hand-worked numbers, the
HEARTBEAT, DO_SET_MODE / SET_MODE decoding, the offboard-signal rules and PX4's takeoff; then one
pymavlink flight over UDP against `python -m sitl --autopilot px4` at 8x: HEARTBEAT says PX4,
`mode_mapping()` is pymavlink's PX4 map, OFFBOARD is refused without a setpoint stream and
accepted with one, a velocity stream moves the vehicle, stopping it falls back to AUTO.LOITER
after COM_OF_LOSS_T, takeoff from the ground and land. Last, `--autopilot` through `skyfleet
sitl` and the launcher to each vehicle.
"""

from __future__ import annotations

import argparse
import math
import signal
import subprocess
import sys
import time
from types import SimpleNamespace

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M
from sitl_helpers import (
    REPO,
    VehicleProcess,
    arm,
    command,
    connect,
    free_base_port,
    latest,
    recv,
    velocity_setpoint,
)

from sitl.config import AUTOPILOT_NAMES, VehicleConfig
from sitl.control import ControlConfig, Controller
from sitl.geo import GeoOrigin
from sitl.launcher import Spawn, vehicle_argv
from sitl.link import Counters
from sitl.mavlink.autopilots import AUTOPILOTS, PX4, px4_custom_mode, px4_main_sub
from sitl.mavlink.commands import on_command_int, on_command_long, on_set_mode
from sitl.modes import Mode, Now, Sub
from sitl.outbox import Outbox
from sitl.params import ParamTable, default_params
from sitl.px4 import Px4Flight
from sitl.state import VehicleState
from sitl.telemetry import LoadMeter, Snapshot, Telemetry, heartbeat
from skyfleet.commands.sitl import add_arguments, sitl_argv

OFFBOARD = 393_216  # 6 << 16
AUTO_TAKEOFF = 33_816_576  # 4 << 16 | 2 << 24 = 262 144 + 33 554 432
AUTO_LOITER = 50_593_792  # 4 << 16 | 3 << 24 = 262 144 + 50 331 648
AUTO_RTL = 84_148_224  # 4 << 16 | 5 << 24 = 262 144 + 83 886 080
AUTO_LAND = 100_925_440  # 4 << 16 | 6 << 24 = 262 144 + 100 663 296
HOME_AMSL_M = 488.0
TEMP_REJECTED = M.MAV_RESULT_TEMPORARILY_REJECTED
GCS = M.MAVLink(None, 255, 190)
ADDR = ("127.0.0.1", 9)


# --- the encoding -----------------------------------------------------------------------------
def test_custom_mode_packs_main_mode_in_byte_2_and_sub_mode_in_byte_3():
    assert px4_custom_mode(6) == OFFBOARD and px4_custom_mode(4, 3) == AUTO_LOITER
    assert px4_main_sub(AUTO_LAND) == (4, 6) and px4_main_sub(AUTO_RTL | 0xBEEF) == (4, 5)
    flown = {Mode.GUIDED: OFFBOARD, Mode.LOITER: AUTO_LOITER, Mode.RTL: AUTO_RTL}
    assert {m: PX4.custom_mode(m) for m in flown} == flown
    assert PX4.custom_mode(Mode.LAND) == AUTO_LAND
    # a climb in LOITER is PX4's AUTO.TAKEOFF; the hold after it AUTO.LOITER
    assert PX4.custom_mode(Mode.LOITER, Sub.TAKEOFF) == AUTO_TAKEOFF
    assert PX4.custom_mode(Mode.LOITER, Sub.HOLD) == AUTO_LOITER
    assert all(PX4.decode(PX4.custom_mode(m)) == m for m in PX4.custom_modes)
    assert PX4.decode(AUTO_LOITER | 0x1234) == Mode.LOITER  # reserved bytes 0-1 ignored
    assert PX4.decode(OFFBOARD | 7 << 24) == Mode.GUIDED  # a sub mode counts only in AUTO
    assert PX4.decode(4 << 16 | 4 << 24) is None and PX4.decode(1 << 32) is None  # not flown
    assert set(AUTOPILOTS) == set(AUTOPILOT_NAMES) == {"ardupilot", "px4"}


def test_numbers_agree_with_pymavlink_px4_map():
    for mode, name in [(Mode.GUIDED, "OFFBOARD"), (Mode.LOITER, "LOITER"), (Mode.RTL, "RTL"),
                       (Mode.LAND, "LAND")]:  # fmt: skip
        assert mavutil.interpret_px4_mode(29, PX4.custom_mode(mode)) == name
        base, main, sub = mavutil.px4_map[name]
        # CUSTOM_MODE 1 | AUTO 4 | GUIDED 8 | STABILIZE 16 = 29, in every flown mode
        assert base == PX4.base_mode(mode, armed=False) == 29
        assert PX4.decode(PX4.command_mode(main, sub)) == mode
    assert mavutil.interpret_px4_mode(29, AUTO_TAKEOFF) == "TAKEOFF"


def _snapshot(**kw) -> Snapshot:
    state = VehicleState(47.4, 8.5, 498.0, (0.0, 0.0, -10.0), (0.0,) * 3, (0.0,) * 3, (0.0,) * 3,
                         10.0)  # fmt: skip
    base = dict(sysid=1, sim_s=1.0, start_unix_s=0.0, state=state, origin=None, modes=PX4,
                mode=Mode.GUIDED, kind=Sub.VELOCITY, armed=True, landed=False, gcs_failsafe=False,
                fence_breached=False, throttle=0.5, current_a=10.0, consumed_mah=0.0,
                batt_capacity_mah=5000.0, counters=Counters())  # fmt: skip
    return Snapshot(**{**base, **kw})


def test_heartbeat_says_px4():
    hb = heartbeat(_snapshot())
    # QUADROTOR 2, MAV_AUTOPILOT_PX4 12; base 29 | SAFETY_ARMED 128 = 157; ACTIVE 4
    assert (hb.type, hb.autopilot, hb.base_mode, hb.custom_mode, hb.system_status) == (
        2, 12, 157, OFFBOARD, 4)  # fmt: skip
    hb = heartbeat(_snapshot(mode=Mode.LOITER, kind=Sub.TAKEOFF))
    assert (hb.base_mode, hb.custom_mode) == (157, AUTO_TAKEOFF)
    hb = heartbeat(_snapshot(mode=Mode.LOITER, kind=Sub.IDLE, armed=False))
    assert (hb.base_mode, hb.custom_mode, hb.system_status) == (29, AUTO_LOITER, 3)


def test_px4_parameters_replace_guid_timeout():
    px4 = {p.name: p.value for p in default_params(1, 1.0, 25.0, "px4")}
    ardu = {p.name for p in default_params(1, 1.0, 25.0)}
    assert px4["COM_OF_LOSS_T"] == 1.0 and px4["COM_OBL_RC_ACT"] == 5  # Hold
    assert px4["MIS_TAKEOFF_ALT"] == 2.5 and "GUID_TIMEOUT" not in px4
    assert px4["MPC_XY_VEL_MAX"] == 12.0  # PX4's default horizontal speed limit
    px4_only = {"COM_OF_LOSS_T", "COM_OBL_RC_ACT", "MIS_TAKEOFF_ALT", "MPC_XY_VEL_MAX"}
    assert set(px4) - px4_only == ardu - {"GUID_TIMEOUT"} and len(px4) == len(ardu) + 3


# --- the rules, without UDP -------------------------------------------------------------------
def _host(agl_m: float = 0.0, vel=(0.0, 0.0, 0.0)):
    """A PX4 vehicle's parts on a fixed state: on the ground, or flying at `agl_m`."""
    cfg = VehicleConfig(autopilot="px4", spawn_agl_m=agl_m)  # flying: armed, holding in LOITER
    params = ParamTable(default_params(1, 1.0, 25.0, "px4"))
    origin = GeoOrigin(cfg.lat_deg, cfg.lon_deg, HOME_AMSL_M)
    state = VehicleState(cfg.lat_deg, cfg.lon_deg, HOME_AMSL_M + agl_m, (0.0, 0.0, -agl_m), vel,
                         (0.0,) * 3, (0.0,) * 3, agl_m)  # fmt: skip
    ctl = Controller(ControlConfig(physics_hz=250.0, vel_hz=50.0))
    h = SimpleNamespace(cfg=cfg, params=params, out=Outbox(), origin=origin, modes=PX4,
                        counters=Counters(), sim_s=2.0, wall_s=lambda: 100.0,
                        telemetry=Telemetry(LoadMeter(0.0)), snapshot=lambda: None)  # fmt: skip
    h.flight = Px4Flight(cfg, params, ctl, origin, h.out, state)
    h.flight.failsafes(Now(2.0, 100.0))
    return h


def _acks(h) -> list:
    """(result, text) of what the host sent: COMMAND_ACK results and STATUSTEXT texts."""
    return [m.result if m.get_type() == "COMMAND_ACK" else m.text for m, _ in h.out.drain()]


def _wire(msg):
    """The message as the vehicle decodes it (sender ids from the packed header)."""
    return M.MAVLink(None).decode(bytearray(msg.pack(GCS)))


def _cmd(h, cmd, *p):
    p = list(p) + [0.0] * (7 - len(p))
    on_command_long(h, _wire(GCS.command_long_encode(1, 1, cmd, 0, *p)), ADDR)
    return _acks(h)


def test_do_set_mode_decodes_main_and_sub_mode_and_refuses_what_is_not_flown():
    h = _host()
    assert h.flight.mode == Mode.LOITER  # PX4 without a pilot starts in Hold
    set_mode = M.MAV_CMD_DO_SET_MODE
    # as pymavlink's set_mode("OFFBOARD") sends it: base 29, main 6, sub 0; no stream yet
    assert _cmd(h, set_mode, 29, 6, 0) == [
        TEMP_REJECTED,
        "Switching to Offboard is currently not available",
    ]
    posctl = [M.MAV_RESULT_DENIED, "POSCTL not supported by this vehicle"]
    assert _cmd(h, set_mode, 81, 3, 0) == posctl
    assert _cmd(h, set_mode, 1, 4, 4)[0] == M.MAV_RESULT_DENIED  # AUTO.MISSION
    assert _cmd(h, set_mode, 1, 9, 0)[0] == M.MAV_RESULT_UNSUPPORTED  # no main mode 9
    assert _cmd(h, set_mode, 1, 262, 0)[0] == M.MAV_RESULT_DENIED  # 262 is no byte (not OFFBOARD)
    assert _cmd(h, set_mode, 1, 6, math.nan)[0] == M.MAV_RESULT_DENIED
    assert _cmd(h, set_mode, 29, 4, 5) == ["Mode AUTO.RTL", M.MAV_RESULT_ACCEPTED]
    # SET_MODE carries the packed number; answered with DO_SET_MODE's ACK
    on_set_mode(h, _wire(GCS.set_mode_encode(1, 1, AUTO_LAND | 0x00FF)), ADDR)
    assert _acks(h) == ["Mode AUTO.LAND", M.MAV_RESULT_ACCEPTED] and h.flight.mode == Mode.LAND


def test_offboard_needs_a_stream_and_flies_the_latest_setpoint():
    h = _host(agl_m=10.0)
    f = h.flight
    assert f.set_mode(Mode.GUIDED)[0] == TEMP_REJECTED
    f.follow(None, (2.0, 0.0, 0.0), None, None, Now(2.0, 100.0))
    assert f.guid.kind == Sub.HOLD  # kept, not followed, outside OFFBOARD
    assert f.set_mode(Mode.GUIDED)[0] == M.MAV_RESULT_ACCEPTED
    assert (f.guid.kind, f.guid.vel_ned_mps) == (Sub.VELOCITY, (2.0, 0.0, 0.0))
    f.failsafes(Now(3.0, 101.0))  # 1.0 s = COM_OF_LOSS_T: not lost yet
    f.failsafes(Now(6.0, 100.5))  # 4 s of sim time but only 0.5 s of wall time: not lost
    assert f.mode == Mode.GUIDED


@pytest.mark.parametrize(("action", "mode"), [(5, Mode.LOITER), (4, Mode.LAND), (3, Mode.RTL)])
def test_losing_the_stream_takes_the_com_obl_rc_act_action(action, mode):
    h = _host(agl_m=10.0, vel=(2.0, 0.0, 0.0))
    f = h.flight
    h.params.set("COM_OBL_RC_ACT", action)
    f.follow(None, (2.0, 0.0, 0.0), None, None, Now(2.0, 100.0))
    f.set_mode(Mode.GUIDED)
    h.out.drain()
    f.failsafes(Now(3.1, 101.1))  # silent 1.1 s on both clocks
    name = PX4.name(mode)
    assert f.mode == mode and _acks(h) == [f"Failsafe: no offboard signal, {name}", f"Mode {name}"]
    if mode == Mode.LOITER:
        # hold where a 2 m/s vehicle stops at WPNAV_ACCEL 2.5 m/s²: 2² / (2 · 2.5) = 0.8 m on
        assert f.guid.kind == Sub.HOLD and f.guid.target_ned_m == pytest.approx((0.8, 0, -10))


def test_takeoff_altitude_is_amsl_and_at_least_mis_takeoff_alt():
    h = _host()
    takeoff = M.MAV_CMD_NAV_TAKEOFF
    above_30 = HOME_AMSL_M + 30
    assert _cmd(h, takeoff, 0, 0, 0, 0, 0, 0, above_30)[0] == M.MAV_RESULT_FAILED  # disarmed
    h.flight.arm(True, False, 5.0)  # after READY_AFTER_S
    h.out.drain()
    assert _cmd(h, takeoff, 0, 0, 0, 0, 0, 0, above_30) == [
        "Takeoff to 30.0 m",
        M.MAV_RESULT_ACCEPTED,
    ]
    assert h.flight.guid.target_ned_m == (0.0, 0.0, -30.0) and h.flight.mode == Mode.LOITER
    assert PX4.custom_mode(h.flight.mode, h.flight.guid.kind) == AUTO_TAKEOFF
    # 30 m read as AMSL is below home: PX4 raises it to MIS_TAKEOFF_ALT (2.5 m) and says so
    assert _cmd(h, takeoff, 0, 0, 0, 0, 0, 0, 30.0) == [
        "Using minimum takeoff altitude: 2.50 m",
        "Takeoff to 2.5 m",
        M.MAV_RESULT_ACCEPTED,
    ]
    assert _cmd(h, takeoff, 0, 0, 0, 0, 0, 0, HOME_AMSL_M + 500)[0] == M.MAV_RESULT_DENIED
    # COMMAND_INT in a relative-altitude frame: above home
    msg = GCS.command_int_encode(1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, takeoff, 0, 0, 0, 0,
                                 0, 0, 0, 0, 12.0)  # fmt: skip
    on_command_int(h, _wire(msg), ADDR)
    assert _acks(h)[-1] == M.MAV_RESULT_ACCEPTED and h.flight.guid.target_ned_m[2] == -12.0
    # DO_SET_MODE AUTO.TAKEOFF: to MIS_TAKEOFF_ALT
    assert _cmd(h, M.MAV_CMD_DO_SET_MODE, 29, 4, 2)[-1] == M.MAV_RESULT_ACCEPTED
    assert h.flight.guid.target_ned_m[2] == -2.5


# --- a pymavlink flight over UDP --------------------------------------------------------------
@pytest.fixture
def px4_vehicle():
    v = VehicleProcess("--autopilot", "px4", speedup=8.0)
    yield v
    v.stop()


def _mode_ack(conn, name: str, timeout_s: float = 5.0, vn: float | None = None):
    """pymavlink's set_mode(name) and its ACK, streaming a velocity setpoint meanwhile if `vn`."""
    conn.set_mode(name)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if vn is not None:
            velocity_setpoint(conn, vn, 0.0, 0.0)
        ack = recv(conn, "COMMAND_ACK", 0.1, cond=lambda m: m.command == M.MAV_CMD_DO_SET_MODE)
        if ack is not None:
            return ack.result
    return None


def _stream(conn, vn: float, wall_s: float):
    """Velocity setpoints north at 10 Hz (wall) for `wall_s`; returns the last position."""
    end, last = time.monotonic() + wall_s, None
    while time.monotonic() < end:
        velocity_setpoint(conn, vn, 0.0, 0.0)
        last = recv(conn, "LOCAL_POSITION_NED", 0.1) or last
    return last


def _wait_mode(conn, custom_mode: int, timeout_s: float, texts: list | None = None):
    """The first HEARTBEAT in `custom_mode`, collecting STATUSTEXTs on the way."""

    def match(m):
        if m.get_type() == "STATUSTEXT":
            (texts if texts is not None else []).append(m.text)
            return False
        return m.custom_mode == custom_mode

    return recv(conn, ["HEARTBEAT", "STATUSTEXT"], timeout_s, cond=match)


def test_px4_flight_offboard_stream_loss_and_land(px4_vehicle):
    conn = connect(px4_vehicle.port)
    hb = conn.messages["HEARTBEAT"]
    assert (hb.type, hb.autopilot) == (M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4)
    assert hb.custom_mode == AUTO_LOITER and conn.flightmode == "LOITER"
    assert conn.mode_mapping() is mavutil.px4_map

    # on the ground, disarmed: no stream, no OFFBOARD
    assert _mode_ack(conn, "OFFBOARD") == TEMP_REJECTED
    assert arm(conn).result == M.MAV_RESULT_ACCEPTED
    nan = math.nan
    ack = command(conn, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, nan, nan, nan, HOME_AMSL_M + 10.0)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    assert _wait_mode(conn, AUTO_TAKEOFF, 3.0) is not None
    assert recv(conn, "GLOBAL_POSITION_INT", 10.0, cond=lambda m: m.relative_alt > 9_000)
    assert _wait_mode(conn, AUTO_LOITER, 5.0) is not None  # the climb ends in Hold
    assert conn.flightmode == "LOITER"

    # in the air: still refused without a stream, accepted with one
    assert _mode_ack(conn, "OFFBOARD") == TEMP_REJECTED
    _stream(conn, 4.0, 0.3)
    assert _mode_ack(conn, "OFFBOARD", vn=4.0) == M.MAV_RESULT_ACCEPTED
    start = _stream(conn, 4.0, 0.5)
    end = _stream(conn, 4.0, 1.5)  # ~12 s of vehicle time at 4 m/s north
    assert conn.flightmode == "OFFBOARD"
    assert end.x - start.x > 30.0 and abs(end.vx - 4.0) < 0.5 and abs(end.z + 10.0) < 1.0

    # stop streaming: AUTO.LOITER once silent for COM_OF_LOSS_T (1 s) on both clocks
    t0, texts = time.monotonic(), []
    assert _wait_mode(conn, AUTO_LOITER, 5.0, texts) is not None
    assert 0.9 <= time.monotonic() - t0 < 3.0
    assert "Failsafe: no offboard signal, AUTO.LOITER" in texts
    at_loss = latest(conn, "LOCAL_POSITION_NED")
    time.sleep(1.5)  # ~12 s of vehicle time: braked (4² / (2 · 2.5) = 3.2 m) and holding
    held = latest(conn, "LOCAL_POSITION_NED")
    assert abs(held.vx) < 0.3 and held.x - at_loss.x < 5.0

    ack = command(conn, M.MAV_CMD_NAV_LAND)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    disarmed = recv(conn, "HEARTBEAT", 15.0,
                    cond=lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)  # fmt: skip
    assert disarmed is not None and disarmed.custom_mode == AUTO_LAND
    assert abs(latest(conn, "GLOBAL_POSITION_INT").relative_alt) < 300
    conn.close()


# --- --autopilot through the launchers ----------------------------------------------------------
def test_autopilot_option_reaches_every_vehicle_command_line():
    p = argparse.ArgumentParser()
    add_arguments(p)
    argv = sitl_argv(p.parse_args(["--vehicles", "2", "--autopilot", "px4"]))
    assert argv[argv.index("--autopilot") + 1] == "px4"
    default = sitl_argv(p.parse_args(["--vehicles", "2"]))
    assert default[default.index("--autopilot") + 1] == "ardupilot"
    spawn = Spawn(47.4, 8.5, 488.0, 0.0)
    child = vehicle_argv(0, spawn, 14550, "127.0.0.1", 1.0, None, None, 25.0, 250.0, (), "px4")
    assert child[child.index("--autopilot") + 1] == "px4"
    with pytest.raises(SystemExit):
        p.parse_args(["--autopilot", "inav"])


def test_skyfleet_sitl_autopilot_px4_end_to_end():
    base = free_base_port(1)
    argv = [sys.executable, "-m", "skyfleet", "sitl", "--vehicles", "1", "--on-ground",
            "--speedup", "2", "--base-port", str(base), "--autopilot", "px4"]  # fmt: skip
    proc = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        conn = connect(base, timeout_s=30.0)
        hb = conn.messages["HEARTBEAT"]
        assert (hb.autopilot, hb.custom_mode, conn.flightmode) == (12, AUTO_LOITER, "LOITER")
        conn.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(15) == 0, proc.stderr.read()
        proc.stderr.close()
