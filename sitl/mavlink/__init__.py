"""The MAVLink side of the autopilot: one module per protocol (commands, setpoints, parameters,
missions) and the autopilot's mode encoding. Handlers read typed messages and write to an
`Outbox`; none touches a socket or a clock, so each is testable without UDP.

A handler that refuses well-formed input raises `Refused`; the dispatcher counts it
(SYS_STATUS errors_count1) and sends its text, if any, as a warning."""

from __future__ import annotations


class Refused(Exception):
    """Well-formed input refused (NaN, out of range, wrong frame, rate-limited, not uploader)."""

    def __init__(self, text: str = "") -> None:
        super().__init__(text)
        self.text = text
