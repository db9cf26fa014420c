"""The vehicle's parameter table (ArduCopter names and units where ArduCopter has one).

Values travel as float32 in PARAM_VALUE with ArduPilot's C-cast encoding (an INT32 parameter
of value 3 is sent as 3.0), which is what MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST says.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

REAL32 = 9
"""MAV_PARAM_TYPE_REAL32."""
INT32 = 6
"""MAV_PARAM_TYPE_INT32."""


@dataclass
class Param:
    name: str
    value: float
    ptype: int
    lo: float
    hi: float
    doc: str
    readonly: bool = False


_TABLE: tuple[tuple, ...] = (
    # name, default, type, lo, hi, doc[, read-only]; a default of None comes from the caller
    (
        "SYSID_THISMAV",
        None,
        INT32,
        1,
        255,
        "this vehicle's MAVLink system id (set by --instance)",
        True,
    ),
    (
        "SYSID_MYGCS",
        255,
        INT32,
        1,
        255,
        "ground station sysid whose heartbeats count as the GCS link",
    ),
    ("ARMING_CHECK", 1, INT32, 0, 1, "1: run pre-arm checks (mode armable, landed)"),
    (
        "DISARM_DELAY",
        10,
        INT32,
        0,
        127,
        "s armed on the ground without taking off before auto-disarm (0: never)",
    ),
    ("ANGLE_MAX", 4500, INT32, 1000, 8000, "max lean angle, cdeg"),
    ("WPNAV_SPEED", 1000, REAL32, 20, 2500, "horizontal speed for RTL and position targets, cm/s"),
    (
        "WPNAV_SPEED_UP",
        250,
        REAL32,
        10,
        1000,
        "climb speed for takeoff, RTL and position targets, cm/s",
    ),
    (
        "WPNAV_SPEED_DN",
        150,
        REAL32,
        10,
        500,
        "descent speed for position targets and RTL's fast descent, cm/s",
    ),
    (
        "WPNAV_ACCEL",
        250,
        REAL32,
        50,
        500,
        "horizontal acceleration for position moves and braking, cm/s/s",
    ),
    ("LAND_SPEED", 50, REAL32, 30, 200, "final descent speed below 10 m, cm/s"),
    ("RTL_ALT", 1500, REAL32, 200, 300000, "RTL return altitude above home, cm"),
    (
        "GUID_TIMEOUT",
        3.0,
        REAL32,
        0.1,
        5.0,
        "s without a velocity setpoint in GUIDED before holding position",
    ),
    ("FS_GCS_ENABLE", 1, INT32, 0, 5, "GCS-link-lost action: 0 none, 1 RTL, 5 LAND"),
    (
        "FS_GCS_TIMEOUT",
        5.0,
        REAL32,
        0.5,
        120.0,
        "s without a GCS heartbeat before the GCS failsafe",
    ),
    (
        "FENCE_ENABLE",
        1,
        INT32,
        0,
        1,
        "1: the scenario area (and FENCE_ALT_MAX) is a fence; breach holds at the edge",
    ),
    ("FENCE_ALT_MAX", 120.0, REAL32, 10.0, 1000.0, "fence ceiling above home, m"),
    (
        "FENCE_MARGIN",
        2.0,
        REAL32,
        1.0,
        10.0,
        "distance inside the fence at which the vehicle stops, m",
    ),
    ("BATT_CAPACITY", 5000, INT32, 100, 100000, "battery capacity, mAh"),
    ("SIM_SPEEDUP", None, REAL32, 0.0, 1000.0, "simulation speed-up (0: lockstep)", True),
    (
        "SIM_VEL_MAX",
        None,
        REAL32,
        1.0,
        100.0,
        "v_max: largest accepted velocity setpoint, m/s",
        True,
    ),
)
"""The parameter table, in the order PARAM_REQUEST_LIST streams it."""

_PX4_OFFBOARD: tuple[tuple, ...] = (
    ("COM_OF_LOSS_T", 1.0, REAL32, 0.1, 60.0, "s without offboard setpoints: signal lost"),
    ("COM_OBL_RC_ACT", 5, INT32, 3, 5, "offboard-loss action: 3 Return, 4 Land, 5 Hold"),
    ("MIS_TAKEOFF_ALT", 2.5, REAL32, 1.0, 80.0, "takeoff height above home when none is given, m"),
    ("MPC_XY_VEL_MAX", 12.0, REAL32, 0.0, 40.0, "horizontal speed limit of position control, m/s"),
)
"""PX4's offboard and takeoff parameters; in a PX4 vehicle they stand where GUID_TIMEOUT is."""


def _rows(autopilot: str) -> tuple[tuple, ...]:
    if autopilot != "px4":
        return _TABLE
    rows: list[tuple] = []
    for row in _TABLE:
        rows.extend(_PX4_OFFBOARD if row[0] == "GUID_TIMEOUT" else (row,))
    return tuple(rows)


def default_params(
    sysid: int,
    speedup: float,
    v_max_mps: float,
    autopilot: str = "ardupilot",
    defaults: tuple[tuple[str, float], ...] = (),
) -> list[Param]:
    """The table, in the order PARAM_REQUEST_LIST streams it (PX4: with its offboard rows);
    `defaults` replace the table's values at boot (ArduPilot SITL's ``--defaults`` file),
    checked as a PARAM_SET is (ValueError naming the parameter)."""
    given = {"SYSID_THISMAV": sysid, "SIM_SPEEDUP": speedup, "SIM_VEL_MAX": v_max_mps}
    params = [
        Param(name, given[name] if value is None else value, *rest)
        for name, value, *rest in _rows(autopilot)
    ]
    table = ParamTable(params)
    for name, value in defaults:
        p = table.get(name)
        if p is not None and p.readonly:
            raise ValueError(f"parameter {name} is set by the vehicle, not by --param")
        ok, why = table.set(name, value)
        if not ok:
            raise ValueError(f"--param {name}={value:g}: {why}")
    return params


class ParamTable:
    """Ordered name → Param; `set` checks type, range and read-only."""

    def __init__(self, params: list[Param]) -> None:
        self._list = params
        self._by_name = {p.name: p for p in params}
        self._index = {p.name: i for i, p in enumerate(params)}

    def __len__(self) -> int:
        return len(self._list)

    def __getitem__(self, name: str) -> float:
        return self._by_name[name].value

    def by_index(self, i: int) -> Param | None:
        return self._list[i] if 0 <= i < len(self._list) else None

    def get(self, name: str) -> Param | None:
        return self._by_name.get(name)

    def index(self, name: str) -> int:
        return self._index[name]

    def __iter__(self):
        return iter(self._list)

    def set(self, name: str, value: float) -> tuple[bool, str]:
        """Set a value; returns (accepted, reason)."""
        p = self._by_name.get(name)
        if p is None:
            return False, f"unknown parameter {name!r}"
        if p.readonly:
            return False, f"{name} is read-only"
        if not math.isfinite(value):
            return False, f"{name}: not finite"
        if p.ptype == INT32:
            value = float(int(round(value)))
        if not (p.lo <= value <= p.hi):
            return False, f"{name}: {value:g} outside [{p.lo:g}, {p.hi:g}]"
        p.value = value
        return True, ""
