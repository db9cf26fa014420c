"""Sans-IO checks of the sitl parts (no UDP, no JSBSim): setpoint decoding, guidance steps,
the command table, telemetry encoders and scheduler, parameters, missions, fence, mode encoding.
Expected values are worked out by hand in the comments."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest
from pymavlink.dialects.v20 import common as M

from sitl.config import VehicleConfig
from sitl.control import ControlConfig, Controller
from sitl.failsafe import axis_limit
from sitl.flight import Flight
from sitl.geo import GeoOrigin
from sitl.link import Counters
from sitl.mavlink import Refused
from sitl.mavlink.autopilots import ARDUCOPTER
from sitl.mavlink.commands import on_command_long
from sitl.mavlink.missions import Missions
from sitl.mavlink.params import ParamProtocol
from sitl.mavlink.setpoints import decode_local, resolve
from sitl.modes import GUIDANCE, Guidance, Limits, Mode, Now, Sub
from sitl.outbox import Outbox
from sitl.params import ParamTable, default_params
from sitl.state import VehicleState
from sitl.telemetry import (
    LoadMeter,
    Snapshot,
    Telemetry,
    battery,
    global_position_int,
    heartbeat,
    vfr_hud,
)

GCS = M.MAVLink(None, 255, 190)
ADDR = ("127.0.0.1", 9)
LIM = Limits(v_xy=10.0, v_up=2.5, v_dn=1.5, accel=2.5, land_speed=0.5, rtl_alt_m=15.0,
             guid_timeout_s=3.0)  # fmt: skip


def _wire(msg, enc=GCS):
    """The message as a receiver decodes it (sender ids come from the packed header)."""
    return M.MAVLink(None).decode(bytearray(msg.pack(enc)))


def _state(pos=(0.0, 0.0, -10.0), vel=(0.0, 0.0, 0.0), yaw=0.0, agl=10.0) -> VehicleState:
    return VehicleState(47.4, 8.5, 498.0, pos, vel, (0.0, 0.0, yaw), (0.0, 0.0, 0.0), agl)


def _sp(frame, mask, x=0.0, y=0.0, z=0.0, vx=0.0, vy=0.0, vz=0.0, yaw=0.0, yr=0.0):
    return GCS.set_position_target_local_ned_encode(
        0, 1, 1, frame, mask, x, y, z, vx, vy, vz, 0, 0, 0, yaw, yr
    )


# --- setpoints ------------------------------------------------------------------------------
def test_velocity_setpoint_decodes_and_bad_ones_are_refused():
    sp = decode_local(_sp(M.MAV_FRAME_LOCAL_NED, 0xDC7, vx=1.0, vy=2.0, vz=3.0), 25.0)
    assert sp.pos is None and sp.vel == (1.0, 2.0, 3.0) and sp.yaw is None and sp.yaw_rate is None
    for bad in (
        _sp(M.MAV_FRAME_LOCAL_NED, 0xDC7, vx=math.nan),  # not finite
        _sp(M.MAV_FRAME_LOCAL_NED, 0xDC7, vx=20.0, vy=20.0),  # |v| = 28.3 > 25
        _sp(M.MAV_FRAME_LOCAL_NED, 0xDC7, vz=10.5),  # vz > 10
        _sp(M.MAV_FRAME_LOCAL_NED, 0xDC6, vx=1.0),  # half a position
        _sp(M.MAV_FRAME_GLOBAL, 0xDC7, vx=1.0),  # not a local frame
    ):
        with pytest.raises(Refused):
            decode_local(bad, 25.0)


def test_body_velocity_rotates_by_heading_and_offsets_add_position():
    sp = decode_local(_sp(M.MAV_FRAME_BODY_NED, 0xDC7, vx=4.0), 25.0)
    _, vel = resolve(sp, (0.0, 0.0, 0.0), math.pi / 2)  # nose east: forward is +east
    assert vel == pytest.approx((0.0, 4.0, 0.0), abs=1e-12)
    sp = decode_local(_sp(M.MAV_FRAME_LOCAL_OFFSET_NED, 0xDF8, x=1.0, y=2.0, z=3.0), 25.0)
    pos, _ = resolve(sp, (10.0, 20.0, -5.0), 0.0)
    assert pos == (11.0, 22.0, -2.0)


# --- guidance -------------------------------------------------------------------------------
def test_hold_flies_along_the_line_at_the_braking_speed():
    g = Guidance(kind=Sub.HOLD, target_ned_m=(3.0, 4.0, -10.0))
    # 5 m away: speed = min(5, sqrt(2 * 2.5 * 5) = 5, 10) = 5 along (0.6, 0.8)
    step = GUIDANCE[Sub.HOLD].step(g, _state(), LIM, Now(0.0, 0.0))
    assert step.vel == pytest.approx((3.0, 4.0, 0.0)) and step.guid == g


def test_takeoff_completes_within_half_a_metre_and_holds_there():
    g = Guidance(kind=Sub.TAKEOFF, target_ned_m=(0.0, 0.0, -10.3), yaw_rad=0.0)
    step = GUIDANCE[Sub.TAKEOFF].step(g, _state(yaw=0.2), LIM, Now(0.0, 0.0))
    assert step.guid.kind == Sub.HOLD and step.guid.target_ned_m == (0.0, 0.0, -10.0)
    assert step.guid.yaw_rad == 0.2 and step.text[1] == "Takeoff complete"


def test_velocity_target_advances_and_times_out_to_a_brake_hold():
    g = Guidance(kind=Sub.VELOCITY, target_ned_m=(0.0, 0.0, -10.0), vel_ned_mps=(1.0, 0.0, 0.0))
    step = GUIDANCE[Sub.VELOCITY].step(g, _state(), LIM, Now(1.0, 1.0))
    # target moves 1 m/s * 0.02 s; velocity = 1 + 1.0 * 0.02 position error
    assert step.guid.target_ned_m == pytest.approx((0.02, 0.0, -10.0))
    assert step.vel == pytest.approx((1.02, 0.0, 0.0))
    slow_wall = GUIDANCE[Sub.VELOCITY].step(g, _state(), LIM, Now(3.5, 2.0))
    assert slow_wall.guid.kind == Sub.VELOCITY  # silent on the sim clock only: no timeout
    late = GUIDANCE[Sub.VELOCITY].step(g, _state(vel=(5.0, 0.0, 0.0)), LIM, Now(3.5, 3.5))
    # stops 5 * 5 / (2 * 2.5) = 5 m further on
    assert late.guid.kind == Sub.HOLD and late.guid.timed_out
    assert late.guid.target_ned_m == (5.0, 0.0, -10.0)


def test_rtl_climbs_at_the_climb_limit_and_land_descends_fast_above_10_m():
    climb = GUIDANCE[Sub.RTL_CLIMB].step(Guidance(kind=Sub.RTL_CLIMB), _state((0, 0, -5.0)),
                                         LIM, Now(0, 0))  # fmt: skip
    assert climb.vel == (0.0, 0.0, -2.5)  # 10 m below RTL_ALT: min(sqrt(50), v_up 2.5)
    land = GUIDANCE[Sub.LAND].step(Guidance(kind=Sub.LAND), _state(agl=20.0), LIM, Now(0, 0))
    assert land.vel[2] == 1.5  # max(WPNAV_SPEED_DN 1.5, LAND_SPEED 0.5)


def test_fence_axis_limit_stops_inside_the_edge():
    v, breached = axis_limit(0.0, 10.0, -100.0, 8.0, 2.5)
    assert v == pytest.approx(math.sqrt(40.0)) and not breached  # sqrt(2 * 2.5 * 8)
    v, breached = axis_limit(9.0, 1.0, -100.0, 8.0, 2.5)
    assert v == -0.5 and breached  # 1 m outside: pushed back at 0.5 m/s


# --- commands -------------------------------------------------------------------------------
def _host():
    cfg = VehicleConfig()
    params = ParamTable(default_params(1, 1.0, 25.0))
    out = Outbox()
    ctl = Controller(ControlConfig(physics_hz=250.0, vel_hz=50.0))
    origin = GeoOrigin(cfg.lat_deg, cfg.lon_deg, cfg.ground_alt_m)
    state = _state(pos=(0.0, 0.0, 0.0), agl=0.0)
    h = SimpleNamespace(cfg=cfg, params=params, out=out, origin=origin, modes=ARDUCOPTER,
                        counters=Counters(), sim_s=5.0, wall_s=lambda: 100.0,
                        telemetry=Telemetry(LoadMeter(0.0)))  # fmt: skip
    h.flight = Flight(cfg, params, ctl, origin, out, state)
    h.snapshot = lambda: None
    return h


def _cmd(h, cmd, *p):
    p = list(p) + [0.0] * (7 - len(p))
    on_command_long(h, _wire(GCS.command_long_encode(1, 1, cmd, 0, *p)), ADDR)
    return [(m.get_type(), m, to) for m, to in h.out.drain()]


def test_arming_waits_for_home_and_fix_as_a_stock_autopilot():
    """READY_AFTER_S (4 s) after boot on the ground: before it arming is refused with
    ArduCopter's text, the pre-arm bit is unhealthy and there is no 3D fix."""
    h = _host()
    h.sim_s = 3.9
    sent = _cmd(h, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    ack = [m for t, m, _ in sent if t == "COMMAND_ACK"][0]
    assert ack.result == M.MAV_RESULT_FAILED and not h.flight.armed
    assert any(t == "STATUSTEXT" and "waiting for home" in m.text for t, m, _ in sent)
    assert not h.flight.ready(3.9) and h.flight.ready(4.0)
    h.sim_s = 4.0
    sent = _cmd(h, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    assert [m for t, m, _ in sent if t == "COMMAND_ACK"][0].result == 0 and h.flight.armed


def test_command_table_arms_acks_and_counts_refusals():
    h = _host()
    sent = _cmd(h, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    assert [t for t, _, _ in sent] == ["STATUSTEXT", "COMMAND_ACK"] and h.flight.armed
    ack = sent[1][1]
    assert (ack.result, ack.target_system, ack.target_component, sent[1][2]) == (0, 255, 190, ADDR)
    sent = _cmd(h, M.MAV_CMD_COMPONENT_ARM_DISARM, 0.5)
    assert sent[0][1].result == M.MAV_RESULT_DENIED
    assert (h.counters.refused, h.counters.nacks) == (1, 1)
    assert _cmd(h, 31999)[0][1].result == M.MAV_RESULT_UNSUPPORTED
    sent = _cmd(h, M.MAV_CMD_DO_SET_MODE, 1.0, 77.0)
    assert sent[0][1].result == M.MAV_RESULT_UNSUPPORTED and sent[1][1].text == "mode 77 unknown"
    sent = _cmd(h, M.MAV_CMD_GET_MESSAGE_INTERVAL, 33.0)  # GLOBAL_POSITION_INT at 10 Hz
    assert sent[1][0] == "MESSAGE_INTERVAL" and sent[1][1].interval_us == 100_000


def test_takeoff_needs_arming_and_sets_a_target_above_the_spot():
    h = _host()
    assert h.flight.takeoff(10.0) == (M.MAV_RESULT_FAILED, "Takeoff: not armed")
    h.flight.arm(True, False, 5.0)
    assert h.flight.takeoff(10.0)[0] == M.MAV_RESULT_ACCEPTED
    assert h.flight.guid.kind == Sub.TAKEOFF and h.flight.guid.target_ned_m == (0.0, 0.0, -10.0)


# --- telemetry ------------------------------------------------------------------------------
def _snap(**kw) -> Snapshot:
    base = dict(sysid=1, sim_s=12.5, start_unix_s=0.0, origin=GeoOrigin(47.4, 8.5, 488.0),
                state=_state(pos=(1.0, 2.0, -12.5), vel=(3.0, 4.0, 0.0), yaw=-math.pi / 2),
                modes=ARDUCOPTER, mode=Mode.GUIDED, kind=Sub.HOLD, armed=True, landed=False,
                gcs_failsafe=False, fence_breached=False, throttle=0.5, current_a=10.0,
                consumed_mah=2500.0, batt_capacity_mah=5000.0, counters=Counters())  # fmt: skip
    base.update(kw)
    return Snapshot(**base)


def test_encoders_read_the_snapshot():
    gp = global_position_int(_snap())
    # heading -90° → 270.00°; 3, 4 m/s → 300, 400 cm/s; 12.5 m up → 12500 mm
    assert (gp.hdg, gp.vx, gp.vy, gp.relative_alt, gp.time_boot_ms) == (
        27000,
        300,
        400,
        12500,
        12500,
    )
    hud = vfr_hud(_snap())
    assert (hud.groundspeed, hud.heading, hud.throttle) == (5.0, 270, 50)
    assert battery(_snap()) == (pytest.approx(14.9), 10.0, 50)  # 13.2 + 3.6 / 2 - 0.01 * 10
    hb = heartbeat(_snap())
    # CUSTOM_MODE_ENABLED 1 | GUIDED_ENABLED 8 | STABILIZE_ENABLED 16 | SAFETY_ARMED 128
    assert (hb.autopilot, hb.base_mode, hb.custom_mode, hb.system_status) == (3, 153, 4, 4)
    assert heartbeat(_snap(gcs_failsafe=True)).system_status == M.MAV_STATE_CRITICAL


def test_scheduler_sends_on_interval_and_set_interval_changes_it():
    tm = Telemetry(LoadMeter(0.0))
    assert len(list(tm.due(0.0))) == 10  # everything at t = 0
    assert list(tm.due(0.05)) == []
    positions = {M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED}
    assert set(tm.due(0.1)) == positions | {M.MAVLINK_MSG_ID_ATTITUDE}
    assert tm.set_interval(33.0, 50_000.0, 0.1) == (M.MAV_RESULT_ACCEPTED, "")
    assert list(tm.due(0.1)) == [33] and list(tm.due(0.15)) == [33]
    assert tm.set_interval(33.0, 100.0, 0.2)[0] == M.MAV_RESULT_DENIED  # 10 kHz


def test_modes_encode_as_arducopter_numbers():
    assert ARDUCOPTER.decode(4) == Mode.GUIDED and ARDUCOPTER.decode(1) is None
    assert all(ARDUCOPTER.decode(ARDUCOPTER.custom_mode(m)) == m for m in Mode)


# --- parameters and missions ----------------------------------------------------------------
def test_param_list_is_rate_limited_and_set_answers_the_value_in_force():
    table, out = ParamTable(default_params(1, 1.0, 25.0)), Outbox()
    pp = ParamProtocol(table, out)
    pp.request_list(None, ADDR, 10.0)
    assert len(out.drain()) == len(table) == 20
    with pytest.raises(Refused):
        pp.request_list(None, ADDR, 10.5)
    pp.request_list(None, ADDR, 11.0)
    out.drain()
    pp.set(GCS.param_set_encode(1, 1, b"RTL_ALT", 2000.0, 9), ADDR)
    sent = out.drain()
    assert [to for _, to in sent] == [ADDR, None] and sent[0][0].param_value == 2000.0
    with pytest.raises(Refused):
        pp.set(GCS.param_set_encode(1, 1, b"RTL_ALT", 1e9, 9), ADDR)
    texts = [m for m, _ in out.drain()]
    assert texts[0].get_type() == "STATUSTEXT" and texts[1].param_value == 2000.0
    with pytest.raises(Refused, match="unknown parameter"):
        pp.set(GCS.param_set_encode(1, 1, b"NOPE", 1.0, 9), ADDR)


def test_mission_upload_belongs_to_its_sender_and_downloads_as_int():
    out = Outbox()
    ms = Missions(out)
    ms.on_count(_wire(GCS.mission_count_encode(1, 1, 2, 0)), ADDR)
    assert out.drain()[0][0].seq == 0
    other = M.MAVLink(None, 7, 1)
    with pytest.raises(Refused):
        foreign = other.mission_item_int_encode(1, 1, 0, 3, 16, 0, 1, 0, 0, 0, 0, 1, 2, 3.0)
        ms.on_item(_wire(foreign, other), ADDR)
    ms.on_item(
        _wire(GCS.mission_item_encode(1, 1, 0, 3, 16, 0, 1, 0, 0, 0, 0, 47.5, 8.25, 20.0)), ADDR
    )
    assert out.drain()[0][0].seq == 1
    ms.on_item(
        _wire(GCS.mission_item_int_encode(1, 1, 1, 3, 16, 0, 1, 0, 0, 0, 0, 1, 2, 3.0)), ADDR
    )
    assert out.drain()[0][0].type == M.MAV_MISSION_ACCEPTED
    ms.on_request(GCS.mission_request_int_encode(1, 1, 0, 0), ADDR)
    item = out.drain()[0][0]
    assert (item.x, item.y, item.z) == (475000000, 82500000, 20.0)  # degE7
