"""MAVLink 2 message signing on the vehicle link, with ArduPilot's rules.

A vehicle without a key (a bare ``python -m sitl``) is unsigned: it takes every frame, as a
stock autopilot does, so MAVProxy, MAVSDK and pymavlink fly it unchanged. With a key — given at
launch (``--signing-key FILE``) or set by SETUP_SIGNING — it signs everything it sends, and of
what it receives takes only frames signed with that key, except the short list ArduPilot
accepts unsigned (RADIO_STATUS, RADIO: a telemetry radio's own reports). A signed frame passes
when its signature is right and its timestamp moves its stream (link id, system, component)
forward; a new stream may start at most a minute behind the vehicle's own signing clock (the
MAVLink signing spec). The signature is checked before the stream's timestamp is touched, so a
forged frame cannot lock a genuine sender out. Each refusal is counted by reason.

SETUP_SIGNING is taken only while disarmed (as ArduPilot: no key change in flight) and, once a
key is set, only signed with it; a zero key with a zero timestamp switches signing off.
"""

from __future__ import annotations

import hashlib
import hmac
from collections.abc import Callable

KEY_BYTES = 32
EPOCH_2015_S = 1_420_070_400
"""Signing timestamps count 10 µs units from 2015-01-01 00:00:00 UTC."""
NEW_STREAM_BEHIND = 60 * 100_000
"""A new stream's first timestamp may be at most one minute behind the vehicle's clock."""
ALLOW_UNSIGNED = frozenset({"RADIO_STATUS", "RADIO"})
"""What ArduPilot takes unsigned on a signed link (GCS_Signing.cpp's accept list)."""
IFLAG_SIGNED = 0x01
REASONS = ("unsigned", "bad_signature", "replay")


def stamp_of(unix_s: float) -> int:
    """A signing timestamp (10 µs units since 2015) for a Unix time in seconds."""
    return max(int((unix_s - EPOCH_2015_S) * 100_000), 0)


def read_key(path: str) -> bytes:
    """A signing key file: 32 raw bytes, or 64 hex digits (and optional white space);
    ValueError saying what was found otherwise."""
    with open(path, "rb") as f:
        raw = f.read(4096)
    if len(raw) == KEY_BYTES:
        return raw
    try:
        key = bytes.fromhex(raw.decode("ascii").strip())
    except (UnicodeDecodeError, ValueError):
        key = b""
    if len(key) != KEY_BYTES:
        raise ValueError(f"{len(raw)} bytes: expected a 32-byte key (raw, or 64 hex digits)")
    return key


class LinkSigning:
    """The vehicle's signing state: its key (None: unsigned), its clock and the streams."""

    def __init__(self, key: bytes | None, unix_s: Callable[[], float]) -> None:
        self._unix_s = unix_s
        self.key: bytes | None = None
        self.timestamp = 0
        """The vehicle's signing clock (10 µs units): never behind the newest frame taken."""
        self.streams: dict[tuple[int, int, int], int] = {}
        self.refused = dict.fromkeys(REASONS, 0)
        self.set_key(key, 0)

    @property
    def active(self) -> bool:
        return self.key is not None

    def set_key(self, key: bytes | None, initial_timestamp: int) -> None:
        """A new key (all zero with timestamp 0, or None: signing off); streams start over."""
        off = key is None or (not any(key) and initial_timestamp == 0)
        self.key = None if off else bytes(key)  # type: ignore[arg-type]
        self.timestamp = max(initial_timestamp, stamp_of(self._unix_s()))
        self.streams.clear()

    def outgoing_stamp(self) -> int:
        """The timestamp for the next frame sent: the clock, at least one past the last."""
        self.timestamp = max(self.timestamp + 1, stamp_of(self._unix_s()))
        return self.timestamp

    def check(self, mtype: str, frame: bytes) -> str:
        """Why the frame (one whole MAVLink frame, as received) is refused; "" to take it."""
        if self.key is None:
            return ""
        signed = len(frame) > 13 and frame[0] == 0xFD and frame[2] & IFLAG_SIGNED
        reason = ""
        if not signed:
            reason = "" if mtype in ALLOW_UNSIGNED else "unsigned"
        elif not hmac.compare_digest(
            hashlib.sha256(self.key + frame[:-6]).digest()[:6], frame[-6:]
        ):
            reason = "bad_signature"
        else:
            reason = self._advance(frame)
        if reason:
            self.refused[reason] += 1
        return reason

    def _advance(self, frame: bytes) -> str:
        stamp = int.from_bytes(frame[-12:-6], "little")
        stream = (frame[-13], frame[5], frame[6])
        last = self.streams.get(stream)
        if last is None and stamp + NEW_STREAM_BEHIND < self.timestamp:
            return "replay"
        if last is not None and stamp <= last:
            return "replay"
        self.streams[stream] = stamp
        self.timestamp = max(self.timestamp, stamp)
        return ""

    @property
    def refused_total(self) -> int:
        return sum(self.refused.values())
