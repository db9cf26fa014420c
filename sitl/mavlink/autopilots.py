"""How flight modes are encoded on the wire, one table per autopilot (HEARTBEAT autopilot,
base_mode and custom_mode; DO_SET_MODE and SET_MODE decoding). Today: ArduCopter's."""

from __future__ import annotations

from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from sitl.modes import Mode


@dataclass(frozen=True)
class ModeEncoding:
    """One autopilot's mode numbers; a new autopilot is a new instance in `AUTOPILOTS`."""

    autopilot: int
    """HEARTBEAT.autopilot (MAV_AUTOPILOT_*)."""
    custom_modes: dict[Mode, int]
    """Mode → custom_mode."""
    guided_flag_modes: frozenset[Mode]
    """Modes that set MAV_MODE_FLAG_GUIDED_ENABLED in base_mode."""

    def custom_mode(self, mode: Mode) -> int:
        return self.custom_modes[mode]

    def decode(self, custom_mode: int) -> Mode | None:
        """The mode a DO_SET_MODE / SET_MODE custom_mode names, None if unknown."""
        for mode, number in self.custom_modes.items():
            if number == custom_mode:
                return mode
        return None

    def base_mode(self, mode: Mode, armed: bool) -> int:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if mode in self.guided_flag_modes:
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        return base


ARDUCOPTER = ModeEncoding(
    autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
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

AUTOPILOTS: dict[str, ModeEncoding] = {"ardupilot": ARDUCOPTER}
"""Encodings by autopilot name."""
