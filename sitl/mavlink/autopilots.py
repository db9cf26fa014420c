"""What differs on the wire between the autopilots this vehicle can pose as, one `ModeEncoding`
per autopilot: HEARTBEAT autopilot, base_mode and custom_mode; DO_SET_MODE and SET_MODE
decoding; which numbers name modes it knows but does not fly; and what NAV_TAKEOFF's altitude
is measured from. Entries: ArduCopter's (the default) and PX4's."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from sitl.modes import Mode, Sub

C = mavlink


@dataclass(frozen=True)
class ModeEncoding:
    """One autopilot's mode numbers; a new autopilot is a new instance in `AUTOPILOTS`."""

    autopilot: int
    """HEARTBEAT.autopilot (MAV_AUTOPILOT_*)."""
    custom_modes: dict[Mode, int]
    """Mode → custom_mode."""
    guided_flag_modes: frozenset[Mode]
    """Modes that set MAV_MODE_FLAG_GUIDED_ENABLED in base_mode."""
    base_flags: int = C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | C.MAV_MODE_FLAG_STABILIZE_ENABLED
    """base_mode bits set in every mode (SAFETY_ARMED is added when armed)."""
    sub_modes: dict[tuple[Mode, Sub], int] = field(default_factory=dict)
    """(mode, guidance sub-mode) → custom_mode, where the autopilot reports one of its own."""
    refused: dict[int, str] = field(default_factory=dict)
    """custom_mode → name of modes the autopilot has but this vehicle cannot fly (DENIED)."""
    names: dict[Mode, str] = field(default_factory=dict)
    """Mode → the autopilot's name for it in STATUSTEXTs (default: the Mode's name)."""
    packed: bool = False
    """custom_mode is PX4's union (main mode byte 2, sub mode byte 3); DO_SET_MODE carries
    them in param2 and param3."""
    takeoff_mode: int | None = None
    """custom_mode that asks for a takeoff (PX4's AUTO.TAKEOFF), None if there is none."""
    takeoff_amsl: bool = False
    """NAV_TAKEOFF param7 is AMSL (PX4) rather than above home (ArduCopter)."""

    def custom_mode(self, mode: Mode, kind: Sub | None = None) -> int:
        """The number HEARTBEAT reports for `mode` (and, where the autopilot has one, `kind`)."""
        if kind is not None and (mode, kind) in self.sub_modes:
            return self.sub_modes[mode, kind]
        return self.custom_modes[mode]

    def canonical(self, custom_mode: int) -> int:
        """The number as this autopilot reads it (PX4: reserved bytes and stray sub modes off)."""
        return px4_canonical(custom_mode) if self.packed else custom_mode

    def decode(self, custom_mode: int) -> Mode | None:
        """The mode a DO_SET_MODE / SET_MODE custom_mode names, None if unknown."""
        custom_mode = self.canonical(custom_mode)
        for mode, number in self.custom_modes.items():
            if number == custom_mode:
                return mode
        return None

    def command_mode(self, param2: float, param3: float) -> int | None:
        """The custom_mode DO_SET_MODE's param2 (finite) and, packed, param3 name; None when
        param3 is not finite or either is no byte."""
        if not self.packed:
            return int(param2)
        if not math.isfinite(param3):
            return None
        main, sub = int(param2), int(param3)
        if not (0 <= main <= 0xFF and 0 <= sub <= 0xFF):
            return None
        return px4_custom_mode(main, sub)

    def name(self, mode: Mode) -> str:
        return self.names.get(mode, mode.name)

    def base_mode(self, mode: Mode, armed: bool) -> int:
        base = self.base_flags
        if mode in self.guided_flag_modes:
            base |= C.MAV_MODE_FLAG_GUIDED_ENABLED
        if armed:
            base |= C.MAV_MODE_FLAG_SAFETY_ARMED
        return base


ARDUCOPTER = ModeEncoding(
    autopilot=C.MAV_AUTOPILOT_ARDUPILOTMEGA,
    custom_modes={  # ArduCopter/mode.h
        Mode.STABILIZE: 0,
        Mode.ALT_HOLD: 2,
        Mode.AUTO: 3,
        Mode.GUIDED: 4,
        Mode.LOITER: 5,
        Mode.RTL: 6,
        Mode.LAND: 9,
        Mode.BRAKE: 17,
    },
    guided_flag_modes=frozenset({Mode.GUIDED, Mode.RTL, Mode.AUTO}),
)


# --- PX4 ------------------------------------------------------------------------------------
# px4_custom_mode.h: main modes and AUTO's sub modes.
PX4_MANUAL, PX4_ALTCTL, PX4_POSCTL, PX4_AUTO = 1, 2, 3, 4
PX4_ACRO, PX4_OFFBOARD, PX4_STABILIZED, PX4_RATTITUDE = 5, 6, 7, 8
PX4_READY, PX4_TAKEOFF, PX4_LOITER, PX4_MISSION = 1, 2, 3, 4
PX4_RTL, PX4_LAND, PX4_RTGS, PX4_FOLLOW_TARGET, PX4_PRECLAND = 5, 6, 7, 8, 9


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """PX4's `px4_custom_mode` union as one uint32: bytes 0-1 reserved, main mode in byte 2,
    sub mode in byte 3."""
    return main_mode << 16 | sub_mode << 24


def px4_main_sub(custom_mode: int) -> tuple[int, int]:
    """(main mode, sub mode) of a packed custom_mode."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def px4_canonical(custom_mode: int) -> int:
    """The mode a packed number names: reserved bytes dropped, and the sub mode too outside AUTO
    (PX4 reads a sub mode only in AUTO). Numbers that are no uint32 stay as they are (unknown)."""
    if not 0 <= custom_mode <= 0xFFFFFFFF:
        return custom_mode
    main, sub = px4_main_sub(custom_mode)
    return px4_custom_mode(main, sub if main == PX4_AUTO else 0)


_PX4_REFUSED = {
    px4_custom_mode(PX4_MANUAL): "MANUAL",
    px4_custom_mode(PX4_ALTCTL): "ALTCTL",
    px4_custom_mode(PX4_POSCTL): "POSCTL",
    px4_custom_mode(PX4_ACRO): "ACRO",
    px4_custom_mode(PX4_STABILIZED): "STABILIZED",
    px4_custom_mode(PX4_RATTITUDE): "RATTITUDE",
    px4_custom_mode(PX4_AUTO): "AUTO.MISSION",  # AUTO without a sub mode is a mission
    px4_custom_mode(PX4_AUTO, PX4_READY): "AUTO.READY",
    px4_custom_mode(PX4_AUTO, PX4_MISSION): "AUTO.MISSION",
    px4_custom_mode(PX4_AUTO, PX4_RTGS): "AUTO.RTGS",
    px4_custom_mode(PX4_AUTO, PX4_FOLLOW_TARGET): "AUTO.FOLLOW_TARGET",
    px4_custom_mode(PX4_AUTO, PX4_PRECLAND): "AUTO.PRECLAND",
}

PX4 = ModeEncoding(
    autopilot=C.MAV_AUTOPILOT_PX4,
    custom_modes={
        Mode.GUIDED: px4_custom_mode(PX4_OFFBOARD),
        Mode.LOITER: px4_custom_mode(PX4_AUTO, PX4_LOITER),
        Mode.RTL: px4_custom_mode(PX4_AUTO, PX4_RTL),
        Mode.LAND: px4_custom_mode(PX4_AUTO, PX4_LAND),
    },
    guided_flag_modes=frozenset(),
    # PX4 reports AUTO | GUIDED | STABILIZE for every AUTO mode and OFFBOARD
    base_flags=C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    | C.MAV_MODE_FLAG_AUTO_ENABLED
    | C.MAV_MODE_FLAG_GUIDED_ENABLED
    | C.MAV_MODE_FLAG_STABILIZE_ENABLED,
    sub_modes={(Mode.LOITER, Sub.TAKEOFF): px4_custom_mode(PX4_AUTO, PX4_TAKEOFF)},
    refused=_PX4_REFUSED,
    names={
        Mode.GUIDED: "OFFBOARD",
        Mode.LOITER: "AUTO.LOITER",
        Mode.RTL: "AUTO.RTL",
        Mode.LAND: "AUTO.LAND",
    },
    packed=True,
    takeoff_mode=px4_custom_mode(PX4_AUTO, PX4_TAKEOFF),
    takeoff_amsl=True,
)

AUTOPILOTS: dict[str, ModeEncoding] = {"ardupilot": ARDUCOPTER, "px4": PX4}
"""Encodings by autopilot name (`--autopilot`)."""
