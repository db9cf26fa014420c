"""`--autopilot px4`: PX4's mode encoding, sans-IO (no UDP, no JSBSim): the custom_mode
packing with hand-worked numbers, agreement with pymavlink's PX4 map, the HEARTBEAT."""

from __future__ import annotations

from pymavlink import mavutil

from sitl.link import Counters
from sitl.mavlink.autopilots import AUTOPILOTS, PX4, px4_custom_mode, px4_main_sub
from sitl.modes import Mode, Sub
from sitl.state import VehicleState
from sitl.telemetry import Snapshot, heartbeat

OFFBOARD = 393_216  # 6 << 16
AUTO_TAKEOFF = 33_816_576  # 4 << 16 | 2 << 24 = 262 144 + 33 554 432
AUTO_LOITER = 50_593_792  # 4 << 16 | 3 << 24 = 262 144 + 50 331 648
AUTO_RTL = 84_148_224  # 4 << 16 | 5 << 24 = 262 144 + 83 886 080
AUTO_LAND = 100_925_440  # 4 << 16 | 6 << 24 = 262 144 + 100 663 296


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
    assert set(AUTOPILOTS) == {"ardupilot", "px4"}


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
