"""An outside MAVLink client still flies a stock sitl vehicle: MAVSDK (its native binding, the
`clients` extra) connects over udpout, asks for the telemetry it reads, arms once the vehicle
is ready (it refuses for its first seconds), takes off, lands, and sees it disarm — in both
encodings. (pymavlink's own flight is tests/test_sitl_flight.py.)"""

from __future__ import annotations

import time

import pytest
from sitl_helpers import VehicleProcess

mavsdk = pytest.importorskip("mavsdk", minversion="4.1", reason="MAVSDK: pip install -e .[clients]")


def _until(check, timeout_s: float, step_s: float = 0.1):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        got = check()
        if got:
            return got
        time.sleep(step_s)
    return None


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_mavsdk_arms_takes_off_and_lands_a_stock_vehicle(autopilot):
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action import Action, ActionError
    from mavsdk.plugins.telemetry import Telemetry

    v = VehicleProcess("--autopilot", autopilot, speedup=4.0)
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        sdk.add_any_connection(f"udpout://127.0.0.1:{v.port}")
        system = sdk.first_autopilot(10.0)
        assert system is not None
        action, telemetry = Action(system), Telemetry(system)
        # what a MAVSDK user does for an ArduPilot that streams nothing unasked
        for set_rate in (telemetry.set_rate_position, telemetry.set_rate_in_air):
            set_rate(5.0)
        action.set_takeoff_altitude(5.0)

        def armed_now() -> bool:
            try:
                action.arm()
                return True
            except ActionError:  # not ready yet ("Arm: AHRS: waiting for home")
                return False

        assert _until(armed_now, 20.0, 0.5)
        action.takeoff()
        assert _until(lambda: telemetry.position().relative_altitude_m > 4.0, 20.0)
        action.land()
        assert _until(lambda: not telemetry.armed(), 30.0)
        assert telemetry.position().relative_altitude_m < 0.5
    finally:
        sdk.destroy()
        v.stop()
