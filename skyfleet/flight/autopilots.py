"""The agent's table of autopilot encodings: how each autopilot family spells the few things
`MavlinkFleet` asks of it, and how to tell them apart from a HEARTBEAT.

One `Autopilot` per family — ArduCopter's (`ARDUPILOT`) and PX4's (`PX4`):

- the guided mode that flies velocity setpoints (GUIDED = 4; PX4's OFFBOARD, main mode 6) and
  the DO_SET_MODE parameters that select it, hold (LOITER / AUTO.LOITER), land and RTL;
- whether the guided mode needs the setpoint stream running before the switch (PX4 refuses
  OFFBOARD without a recent setpoint);
- what NAV_TAKEOFF's param7 means: metres above home (ArduCopter) or AMSL (PX4), so the caller
  sends `takeoff_param7(ap, rel_alt_m, home_amsl_m)`.

Detection (`detect`) reads HEARTBEAT.autopilot: MAV_AUTOPILOT_PX4 is PX4; anything else that
is an autopilot is flown as ArduCopter (the encoding this link always spoke). Pure: no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2


def px4_mode(main: int, sub: int = 0) -> int:
    """PX4's packed custom_mode: main mode in byte 2, sub mode in byte 3."""
    return main << 16 | sub << 24


PX4_MAIN_AUTO = 4


def px4_canonical(custom_mode: int) -> int:
    """A PX4 custom_mode with the reserved bytes dropped, and the sub mode too outside AUTO
    (PX4 reads a sub mode only in AUTO)."""
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    return px4_mode(main, sub if main == PX4_MAIN_AUTO else 0)


@dataclass(frozen=True)
class Autopilot:
    """One autopilot family's encoding of the modes and commands the fleet uses."""

    name: str
    """"ardupilot" or "px4" (what `MavlinkFleet.autopilot` and `skyfleet fly` report)."""
    mav_autopilot: int
    """HEARTBEAT.autopilot (MAV_AUTOPILOT_*)."""
    guided: int
    """custom_mode of the mode that flies velocity setpoints."""
    hold: int
    land: int
    rtl: int
    takeoff: int | None
    """custom_mode reported while the NAV_TAKEOFF climb runs, if the family has its own."""
    set_mode_params: dict[int, tuple[float, float]]
    """custom_mode → DO_SET_MODE (param2, param3) selecting it (param1 CUSTOM_MODE_ENABLED)."""
    stream_before_guided: bool
    """The guided mode is refused unless setpoints are already streaming (PX4's OFFBOARD)."""
    takeoff_amsl: bool
    """NAV_TAKEOFF param7 is AMSL (PX4) rather than above home (ArduCopter)."""
    speed_param: tuple[str, float] = ("WPNAV_SPEED", 0.01)
    """The parameter that caps the guided horizontal speed, and its unit in m/s (ArduCopter's
    WPNAV_SPEED in cm/s; PX4's MPC_XY_VEL_MAX in m/s)."""
    link_timeout_param: str = "GUID_TIMEOUT"
    """The parameter that says how long the guided mode flies on without a setpoint, s
    (ArduCopter's GUID_TIMEOUT; PX4's COM_OF_LOSS_T)."""
    packed: bool = False
    """custom_mode is PX4's union: compare modes with the reserved bytes dropped."""

    def canonical(self, custom_mode: int) -> int:
        """The mode a reported custom_mode names, in this table's numbers."""
        return px4_canonical(int(custom_mode)) if self.packed else int(custom_mode)

    def is_mode(self, custom_mode: int, mode: int) -> bool:
        return custom_mode >= 0 and self.canonical(custom_mode) == mode

    def mode_command(self, mode: int) -> tuple[float, float, float]:
        """DO_SET_MODE param1..param3 selecting ``mode``."""
        p2, p3 = self.set_mode_params[mode]
        return float(mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), p2, p3


def takeoff_param7(ap: Autopilot, rel_alt_m: float, home_amsl_m: float) -> float:
    """NAV_TAKEOFF's param7 for a climb to ``rel_alt_m`` above home: that height for
    ArduCopter, home's AMSL altitude plus it for PX4 (ValueError without a finite home)."""
    if not ap.takeoff_amsl:
        return float(rel_alt_m)
    if not (home_amsl_m == home_amsl_m and abs(home_amsl_m) < 1e5):
        raise ValueError(f"{ap.name} takes off to an AMSL altitude: home altitude unknown")
    return float(home_amsl_m) + float(rel_alt_m)


def home_amsl_from_position(alt_mm: int, relative_alt_mm: int) -> float:
    """Home's AMSL altitude from one GLOBAL_POSITION_INT (alt − relative_alt), m."""
    return (alt_mm - relative_alt_mm) * 1e-3


ARDUPILOT = Autopilot(
    name="ardupilot",
    mav_autopilot=mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA,
    guided=4,
    hold=5,
    land=9,
    rtl=6,
    takeoff=None,
    set_mode_params={m: (float(m), 0.0) for m in (4, 5, 6, 9)},
    stream_before_guided=False,
    takeoff_amsl=False,
)

_OFFBOARD, _LOITER, _LAND, _RTL, _TAKEOFF = (
    px4_mode(6),
    px4_mode(4, 3),
    px4_mode(4, 6),
    px4_mode(4, 5),
    px4_mode(4, 2),
)

PX4 = Autopilot(
    name="px4",
    mav_autopilot=mavlink2.MAV_AUTOPILOT_PX4,
    guided=_OFFBOARD,
    hold=_LOITER,
    land=_LAND,
    rtl=_RTL,
    takeoff=_TAKEOFF,
    set_mode_params={
        m: (float((m >> 16) & 0xFF), float((m >> 24) & 0xFF))
        for m in (_OFFBOARD, _LOITER, _LAND, _RTL)
    },
    stream_before_guided=True,
    takeoff_amsl=True,
    speed_param=("MPC_XY_VEL_MAX", 1.0),
    link_timeout_param="COM_OF_LOSS_T",
    packed=True,
)

AUTOPILOTS: dict[str, Autopilot] = {"ardupilot": ARDUPILOT, "px4": PX4}


def detect(heartbeat_autopilot: int) -> Autopilot | None:
    """The encoding a HEARTBEAT.autopilot announces: PX4's for MAV_AUTOPILOT_PX4, None for
    MAV_AUTOPILOT_INVALID (not an autopilot: a GCS, a camera), ArduCopter's otherwise."""
    if heartbeat_autopilot == mavlink2.MAV_AUTOPILOT_INVALID:
        return None
    if heartbeat_autopilot == mavlink2.MAV_AUTOPILOT_PX4:
        return PX4
    return ARDUPILOT


__all__ = [
    "ARDUPILOT",
    "AUTOPILOTS",
    "PX4",
    "Autopilot",
    "detect",
    "home_amsl_from_position",
    "px4_canonical",
    "px4_mode",
    "takeoff_param7",
]
