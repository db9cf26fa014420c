"""COMMAND_LONG / COMMAND_INT as a table MAV_CMD → handler (as ArduPilot's
`GCS_MAVLINK::handle_command_long_packet`), and SET_MODE. Each handler returns
(MAV_RESULT, reason) and may add messages to send after the COMMAND_ACK, as the spec says."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Protocol

from pymavlink.dialects.v20 import common as mavlink

from sitl.modes import Mode
from sitl.outbox import ENC
from sitl.telemetry import REQUESTABLE

C = mavlink
FORCE_MAGIC = 21196
"""param2 of MAV_CMD_COMPONENT_ARM_DISARM that forces arm/disarm (ArduPilot and PX4)."""


class Host(Protocol):
    """What handlers act on (the vehicle wires it; tests can pass the parts alone)."""

    flight: object
    params: object
    telemetry: object
    counters: object
    origin: object
    cfg: object
    modes: object
    out: object
    sim_s: float

    def snapshot(self): ...

    def wall_s(self) -> float: ...


Result = tuple[int, str]
Handler = Callable[[Host, tuple, "int | None", list], Result]


def set_mode_number(h: Host, custom_mode: int) -> Result:
    mode = h.modes.decode(custom_mode)
    if mode is not None:
        return h.flight.set_mode(mode)
    number = h.modes.canonical(custom_mode)
    if number == h.modes.takeoff_mode:  # PX4's AUTO.TAKEOFF: to its default height
        return h.flight.takeoff(math.nan)
    if number in h.modes.refused:
        return C.MAV_RESULT_DENIED, f"{h.modes.refused[number]} not supported by this vehicle"
    return C.MAV_RESULT_UNSUPPORTED, f"mode {custom_mode} unknown"


def _arm_disarm(h: Host, p: tuple, frame, after: list) -> Result:
    if p[0] not in (0.0, 1.0):
        return C.MAV_RESULT_DENIED, "Arm: param1 must be 0 or 1"
    return h.flight.arm(p[0] == 1.0, p[1] == FORCE_MAGIC, h.sim_s)


def _takeoff(h: Host, p: tuple, frame, after: list) -> Result:
    alt = p[6]
    if h.modes.takeoff_amsl:  # PX4: param7 is AMSL, unless COMMAND_INT says relative
        if frame not in (C.MAV_FRAME_GLOBAL_RELATIVE_ALT, C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            alt = p[6] - h.origin.alt_m
    elif frame is not None and frame in (C.MAV_FRAME_GLOBAL, C.MAV_FRAME_GLOBAL_INT):
        alt = p[6] - h.origin.alt_m
    return h.flight.takeoff(alt)


def _land(h: Host, p: tuple, frame, after: list) -> Result:
    return h.flight.set_mode(Mode.LAND)


def _rtl(h: Host, p: tuple, frame, after: list) -> Result:
    return h.flight.set_mode(Mode.RTL)


def _do_set_mode(h: Host, p: tuple, frame, after: list) -> Result:
    if not (math.isfinite(p[0]) and math.isfinite(p[1])):
        return C.MAV_RESULT_DENIED, "DO_SET_MODE: not finite"
    if not (int(p[0]) & C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
        return C.MAV_RESULT_UNSUPPORTED, "DO_SET_MODE needs a custom mode"
    number = h.modes.command_mode(p[1], p[2])
    if number is None:
        return C.MAV_RESULT_DENIED, "DO_SET_MODE: mode numbers out of range"
    return set_mode_number(h, number)


def _set_interval(h: Host, p: tuple, frame, after: list) -> Result:
    return h.telemetry.set_interval(p[0], p[1], h.sim_s)


def _get_interval(h: Host, p: tuple, frame, after: list) -> Result:
    msgid = int(p[0]) if math.isfinite(p[0]) else -1
    us = h.telemetry.interval_us(msgid)
    after.append(ENC.message_interval_encode(message_id=msgid & 0xFFFF, interval_us=us))
    return C.MAV_RESULT_ACCEPTED, ""


def _request_message(h: Host, p: tuple, frame, after: list) -> Result:
    if not math.isfinite(p[0]):
        return C.MAV_RESULT_DENIED, ""
    msgid = int(p[0])
    if msgid not in REQUESTABLE:
        return C.MAV_RESULT_UNSUPPORTED, ""
    after.append(h.telemetry.encode(msgid, h.snapshot(), h.wall_s()))
    return C.MAV_RESULT_ACCEPTED, ""


def _capabilities(h: Host, p: tuple, frame, after: list) -> Result:
    return _request_message(h, (float(C.MAVLINK_MSG_ID_AUTOPILOT_VERSION),), frame, after)


def _home(h: Host, p: tuple, frame, after: list) -> Result:
    return _request_message(h, (float(C.MAVLINK_MSG_ID_HOME_POSITION),), frame, after)


def _change_speed(h: Host, p: tuple, frame, after: list) -> Result:
    speed = p[1]
    if not math.isfinite(speed) or not (0.2 <= speed <= h.cfg.v_max_mps):
        return C.MAV_RESULT_DENIED, f"Speed {speed:g} m/s out of range"
    h.params.set("WPNAV_SPEED", speed * 100.0)
    return C.MAV_RESULT_ACCEPTED, ""


COMMANDS: dict[int, Handler] = {
    C.MAV_CMD_COMPONENT_ARM_DISARM: _arm_disarm,
    C.MAV_CMD_NAV_TAKEOFF: _takeoff,
    C.MAV_CMD_NAV_LAND: _land,
    C.MAV_CMD_NAV_RETURN_TO_LAUNCH: _rtl,
    C.MAV_CMD_DO_SET_MODE: _do_set_mode,
    C.MAV_CMD_SET_MESSAGE_INTERVAL: _set_interval,
    C.MAV_CMD_GET_MESSAGE_INTERVAL: _get_interval,
    C.MAV_CMD_REQUEST_MESSAGE: _request_message,
    C.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _capabilities,
    C.MAV_CMD_GET_HOME_POSITION: _home,
    C.MAV_CMD_DO_CHANGE_SPEED: _change_speed,
}
"""MAV_CMD → handler; anything else is MAV_RESULT_UNSUPPORTED."""


def ack(h: Host, m, addr, command: int, result: int, reason: str = "") -> None:
    h.out.send(
        ENC.command_ack_encode(
            command=command,
            result=result,
            progress=0,
            result_param2=0,
            target_system=m.get_srcSystem(),
            target_component=m.get_srcComponent(),
        ),
        addr,
    )
    if result != C.MAV_RESULT_ACCEPTED:
        h.counters.nacks += 1
        if reason:
            h.out.text(C.MAV_SEVERITY_WARNING, reason)


def command(h: Host, m, addr, cmd: int, p: tuple, frame: int | None) -> None:
    """Run one command: its handler, the COMMAND_ACK, then what it asked for."""
    after: list = []
    handler = COMMANDS.get(cmd)
    result, why = handler(h, p, frame, after) if handler else (C.MAV_RESULT_UNSUPPORTED, "")
    if result == C.MAV_RESULT_DENIED:
        h.counters.refused += 1
    ack(h, m, addr, cmd, result, why)
    for msg in after:
        h.out.send(msg, addr)


def on_command_long(h: Host, m, addr) -> None:
    p = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
    command(h, m, addr, m.command, p, None)


def on_command_int(h: Host, m, addr) -> None:
    p = (m.param1, m.param2, m.param3, m.param4, float(m.x), float(m.y), m.z)
    command(h, m, addr, m.command, p, m.frame)


def on_set_mode(h: Host, m, addr) -> None:
    if not (m.base_mode & C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
        result, why = C.MAV_RESULT_UNSUPPORTED, "SET_MODE needs a custom mode"
    else:
        result, why = set_mode_number(h, m.custom_mode)
    ack(h, m, addr, C.MAV_CMD_DO_SET_MODE, result, why)
