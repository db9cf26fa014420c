"""What an agent runtime is — the lockstep driver's (all agents on one sim clock) and a node's
(one agent on the swarm clock): an event queue (events in time order, ties in the order they
were pushed), a table of handlers by event kind, and one routing of an agent's outputs."""

from __future__ import annotations

import heapq
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from skyfleet.swarm.offload import Commit, Outcome, Record, Send, Spent, Timer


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


Handler = Callable[[Event, float], None]
"""What an event of one kind does (the event, the time it runs at)."""


class Runtime:
    """The shared part of an agent runtime. A subclass fills `handlers` (event kind → handler;
    "send" and "timer" are the agents' own) and says what becomes of a frame (`send`), a
    finished task (`outcome`), a commitment or record for the chain (`commit`, `record`) and
    energy spent (`spent`); `take` routes an agent's outputs to them."""

    def __init__(self) -> None:
        self.events = EventQueue()
        self.handlers: dict[str, Handler] = {}

    def push(self, at_s: float, kind: str, node: int = -1, item: Any = None) -> None:
        self.events.push(at_s, kind, node, item)

    def take(self, node: int, outs: list, now: float) -> None:
        """Route agent `node`'s outputs at time `now`: a frame due now is sent, a later one
        and a timer wait in the queue; the rest go to the runtime's sinks."""
        for o in outs:
            if isinstance(o, Send):
                if o.at_s <= now:
                    self.send(node, o)
                else:
                    self.push(o.at_s, "send", node, o)
            elif isinstance(o, Timer):
                self.push(o.at_s, "timer", node, o.key)
            elif isinstance(o, Outcome):
                self.outcome(node, o)
            elif isinstance(o, Record):
                self.record(node, o, now)
            elif isinstance(o, Commit):
                self.commit(node, o)
            elif isinstance(o, Spent):
                self.spent(node, o)

    def run_due(
        self, now: float, after: Callable[[], None] | None = None, slack_s: float = 0.0
    ) -> None:
        """Every event due by `now` (+ `slack_s`), in order, each by its kind's handler at
        `now` (`after` runs after each)."""
        while (ev := self.events.pop_due(now + slack_s)) is not None:
            self.handlers[ev.kind](ev, now)
            if after is not None:
                after()

    def send(self, node: int, o: Send) -> None:
        raise NotImplementedError

    def outcome(self, node: int, o: Outcome) -> None:
        raise NotImplementedError

    def commit(self, node: int, c: Commit) -> None:
        raise NotImplementedError

    def record(self, node: int, r: Record, now: float) -> None:
        raise NotImplementedError

    def spent(self, node: int, s: Spent) -> None:
        raise NotImplementedError


__all__ = ["Event", "EventQueue", "Handler", "Runtime"]
