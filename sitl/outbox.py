"""What the parts want sent: an ordered list of (message, destination) the link sends in order."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

ENC = mavlink.MAVLink(None)
"""Encoder for message objects (encoding needs no link state; packing, in the link, does)."""


class Outbox:
    """Messages in the order they were made; destination None means every peer and --out."""

    def __init__(self) -> None:
        self.items: list[tuple[object, tuple | None]] = []

    def send(self, msg, to: tuple | None = None) -> None:
        self.items.append((msg, to))

    def text(self, severity: int, text: str) -> None:
        """A STATUSTEXT to everyone (cut to the field's 50 bytes)."""
        self.send(ENC.statustext_encode(severity=severity, text=text[:50].encode()))

    def drain(self) -> list[tuple[object, tuple | None]]:
        items, self.items = self.items, []
        return items
