"""The event queue of an agent runtime (the lockstep driver's and a node's): events in time
order, ties in the order they were pushed."""

from __future__ import annotations

import heapq
from dataclasses import dataclass, field
from typing import Any


@dataclass(order=True)
class Event:
    at_s: float
    seq: int
    kind: str = field(compare=False)
    node: int = field(compare=False)
    item: Any = field(compare=False)


class EventQueue:
    def __init__(self) -> None:
        self._heap: list[Event] = []
        self._seq = 0

    def push(self, at_s: float, kind: str, node: int = -1, item: Any = None) -> None:
        self._seq += 1
        heapq.heappush(self._heap, Event(at_s, self._seq, kind, node, item))

    def next_at(self) -> float | None:
        """When the next event is due (None: none queued)."""
        return self._heap[0].at_s if self._heap else None

    def pop_due(self, now_s: float) -> Event | None:
        """The next event if it is due by `now_s`."""
        if self._heap and self._heap[0].at_s <= now_s:
            return heapq.heappop(self._heap)
        return None

    def __len__(self) -> int:
        return len(self._heap)


__all__ = ["Event", "EventQueue"]
