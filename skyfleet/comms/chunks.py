"""Large objects over MAVLink 2: fragments of at most 232 bytes (`SKY_CHUNK`) and a receiver
that reassembles them in a bounded buffer.

A MAVLink 2 payload holds at most 255 bytes, so a proposed batch, a certificate, a block or
a state snapshot is cut into `SKY_CHUNK` frames of one (sender, object id). The reassembler
holds at most `max_objects` partial objects and `max_bytes` in all; an object that claims to
be longer than `max_object_bytes`, a fragment that disagrees with its object's first fragment
(kind, count or length), and the oldest partial object when the buffer is full are dropped
and counted — so a flood of never-finished objects costs a bounded amount of memory. Partial
objects older than `timeout_s` are forgotten. Sans-IO: messages and a time in, bytes out.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

CHUNK_BYTES = 232
"""Data bytes per SKY_CHUNK frame."""


def fragment(dialect: Any, sender: int, object_id: int, kind: int, data: bytes) -> list[Any]:
    """`data` as SKY_CHUNK messages (at least one, even for an empty object)."""
    count = max(1, math.ceil(len(data) / CHUNK_BYTES))
    out = []
    for i in range(count):
        part = data[i * CHUNK_BYTES : (i + 1) * CHUNK_BYTES]
        out.append(
            dialect.MAVLink_sky_chunk_message(
                object=object_id,
                sender=sender,
                kind=kind,
                index=i,
                count=count,
                total_len=len(data),
                len=len(part),
                data=part.ljust(CHUNK_BYTES, b"\x00"),
            )
        )
    return out


@dataclass
class _Partial:
    kind: int
    count: int
    total_len: int
    started_s: float
    parts: dict[int, bytes] = field(default_factory=dict)

    def size(self) -> int:
        return sum(len(p) for p in self.parts.values())


class Reassembler:
    """Collects SKY_CHUNK messages into whole objects (see the module docstring)."""

    def __init__(
        self,
        *,
        max_objects: int = 64,
        max_bytes: int = 4 << 20,
        max_object_bytes: int = 1 << 20,
        timeout_s: float = 30.0,
    ) -> None:
        self.max_objects, self.max_bytes = max_objects, max_bytes
        self.max_object_bytes, self.timeout_s = max_object_bytes, timeout_s
        self._partial: OrderedDict[tuple[int, int], _Partial] = OrderedDict()
        self._bytes = 0
        self.dropped = {"too_big": 0, "inconsistent": 0, "evicted": 0, "expired": 0}
        self.completed = 0

    @property
    def buffered_bytes(self) -> int:
        return self._bytes

    def add(self, msg: Any, now_s: float) -> tuple[int, int, int, bytes] | None:
        """Feed one SKY_CHUNK; returns (sender, object id, kind, bytes) when an object is whole."""
        self._expire(now_s)
        key = (msg.sender, msg.object)
        n = min(msg.len, CHUNK_BYTES)
        part = bytes(msg.data)[:n].ljust(n, b"\x00")  # decode strips trailing zero bytes
        if msg.total_len > self.max_object_bytes or msg.count == 0 or msg.index >= msg.count:
            self.dropped[
                "too_big" if msg.total_len > self.max_object_bytes else "inconsistent"
            ] += 1
            return None
        p = self._partial.get(key)
        if p is None:
            if msg.count != max(1, math.ceil(msg.total_len / CHUNK_BYTES)):
                self.dropped["inconsistent"] += 1
                return None
            p = self._partial[key] = _Partial(msg.kind, msg.count, msg.total_len, now_s)
        elif (p.kind, p.count, p.total_len) != (msg.kind, msg.count, msg.total_len):
            self.dropped["inconsistent"] += 1
            return None
        if msg.index not in p.parts:
            p.parts[msg.index] = part
            self._bytes += len(part)
        if len(p.parts) == p.count:
            return self._finish(key, p)
        self._evict()
        return None

    def _finish(self, key: tuple[int, int], p: _Partial) -> tuple[int, int, int, bytes] | None:
        del self._partial[key]
        self._bytes -= p.size()
        data = b"".join(p.parts[i] for i in range(p.count))
        if len(data) != p.total_len:
            self.dropped["inconsistent"] += 1
            return None
        self.completed += 1
        return key[0], key[1], p.kind, data

    def _evict(self) -> None:
        while len(self._partial) > self.max_objects or self._bytes > self.max_bytes:
            _, old = self._partial.popitem(last=False)
            self._bytes -= old.size()
            self.dropped["evicted"] += 1

    def _expire(self, now_s: float) -> None:
        while self._partial:
            key, oldest = next(iter(self._partial.items()))
            if now_s - oldest.started_s <= self.timeout_s:
                break
            del self._partial[key]
            self._bytes -= oldest.size()
            self.dropped["expired"] += 1


__all__ = ["CHUNK_BYTES", "Reassembler", "fragment"]
