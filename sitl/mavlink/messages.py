"""The message table: MAVLink message type → handler, for everything a vehicle answers."""

from __future__ import annotations

import functools
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

from sitl.mavlink import Refused
from sitl.mavlink.commands import on_command_int, on_command_long, on_set_mode
from sitl.mavlink.setpoints import on_setpoint_global, on_setpoint_local
from sitl.outbox import ENC

GCS_TYPES = (mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER)


def on_heartbeat(h, m, addr) -> None:
    """A GCS heartbeat (type GCS or onboard controller, or from SYSID_MYGCS) feeds the watchdog."""
    if m.type in GCS_TYPES or m.get_srcSystem() == h.params["SYSID_MYGCS"]:
        h.flight.gcs.heard(h.sim_s, h.wall_s())


def on_setup_signing(h, m, addr) -> None:
    """SETUP_SIGNING: a new key (a zero key and timestamp: signing off), only while disarmed;
    with a key already set, only a frame signed with it got this far (`sitl.signing`)."""
    if h.armed:
        raise Refused("Signing: won't set up a key while armed")
    h.link.signing.set_key(bytes(m.secret_key), int(m.initial_timestamp))
    h.link.sign_outgoing()
    state = "on" if h.link.signing.active else "off"
    h.out.text(mavlink.MAV_SEVERITY_INFO, f"Signing: {state}")


def on_request_data_stream(h, m, addr) -> None:
    h.telemetry.request_data_stream(m, h.sim_s)


def on_timesync(h, m, addr) -> None:
    if m.tc1 == 0:
        h.out.send(ENC.timesync_encode(tc1=int(h.sim_s * 1e9), ts1=m.ts1), addr)


def handlers(h) -> dict[str, Callable]:
    """Message type → handler(m, addr) bound to the vehicle `h`."""
    pp, ms = h.param_protocol, h.missions
    table: dict[str, Callable] = {
        "HEARTBEAT": on_heartbeat,
        "COMMAND_LONG": on_command_long,
        "COMMAND_INT": on_command_int,
        "SET_MODE": on_set_mode,
        "SET_POSITION_TARGET_LOCAL_NED": on_setpoint_local,
        "SET_POSITION_TARGET_GLOBAL_INT": on_setpoint_global,
        "REQUEST_DATA_STREAM": on_request_data_stream,
        "TIMESYNC": on_timesync,
        "SETUP_SIGNING": on_setup_signing,
    }
    bound = {k: functools.partial(f, h) for k, f in table.items()}
    bound.update(
        {
            "PARAM_REQUEST_LIST": lambda m, addr: pp.request_list(m, addr, h.wall_s()),
            "PARAM_REQUEST_READ": pp.request_read,
            "PARAM_SET": pp.set,
            "MISSION_REQUEST_LIST": ms.on_request_list,
            "MISSION_REQUEST_INT": ms.on_request,
            "MISSION_REQUEST": ms.on_request,
            "MISSION_COUNT": ms.on_count,
            "MISSION_ITEM_INT": ms.on_item,
            "MISSION_ITEM": ms.on_item,
            "MISSION_CLEAR_ALL": ms.on_clear_all,
            "MISSION_SET_CURRENT": ms.on_set_current,
        }
    )
    return bound
