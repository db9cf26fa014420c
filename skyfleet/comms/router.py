"""The medium on real sockets: forwards agents' MAVLink frames with the `Medium`'s delay and loss.

The router is a switch with one UDP port per aircraft: a frame an agent sends to port j is
meant for aircraft j (a broadcast is one frame to each destination port, as the fast path's
consensus network sends one message per destination). The sender is the aircraft whose
registered endpoint address the datagram came from — a datagram from any other address is
dropped (``unknown_endpoint``); the router does not read or check MAVLink (the agents' gates
do). Each frame is delivered to j's endpoint at the time `Medium.transmit` gives for the
aircraft's current positions, or dropped when the link is out of range or in outage.

Positions come from `positions()` (the vehicles' own telemetry, in the swarm), refreshed every
`refresh_s` of simulation time; `now_s()` is the simulation clock. `inject(dst, frame, at_s)`
delivers a frame from outside the A2A medium at a given time (the ground devices' uplink).
The socket work is in `poll` (take datagrams in) and `flush` (send what is due); the caller's
loop calls them in simulation time.
"""

from __future__ import annotations

import heapq
import select
import socket
from collections import Counter
from collections.abc import Callable

import numpy as np

from skyfleet.comms.endpoint import MAX_DATAGRAM, RCVBUF_BYTES
from skyfleet.comms.medium import Medium

SIGNED = 0x01
"""MAVLink 2 incompat flag: the frame carries a 13-byte signature (link id, 48-bit timestamp,
6-byte signature) at its end."""


def _stamp(data: bytes) -> int:
    """The signature timestamp of a signed MAVLink 2 frame (0 for anything else)."""
    if len(data) > 13 and data[0] == 0xFD and data[2] & SIGNED:
        return int.from_bytes(data[-12:-6], "little")
    return 0


class Router:
    def __init__(
        self,
        medium: Medium,
        endpoints: dict[int, tuple[str, int]],
        now_s: Callable[[], float],
        *,
        positions: Callable[[], np.ndarray | None] | None = None,
        refresh_s: float = 0.5,
        host: str = "127.0.0.1",
    ) -> None:
        self.medium = medium
        self._now_s = now_s
        self._positions = positions
        self.refresh_s = refresh_s
        self._refreshed_at = -np.inf
        self._node_of = {tuple(a): n for n, a in endpoints.items()}
        self._endpoint = dict(endpoints)
        self._inbox: dict[int, socket.socket] = {}
        for n in sorted(endpoints):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
            s.bind((host, 0))
            s.setblocking(False)
            self._inbox[n] = s
        self._by_sock = {s.fileno(): n for n, s in self._inbox.items()}
        self._out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._out.bind((host, 0))
        self.source: tuple[str, int] = self._out.getsockname()
        """The address every delivered frame comes from: the one source an agent reads."""
        self._queue: list[tuple[float, int, int, bytes]] = []
        self._seq = 0
        self.forwarded = 0
        self.sent_to: Counter[int] = Counter()
        """Frames sent to each node since the caller last cleared it."""
        self.dropped = {"unknown_endpoint": 0, "range": 0, "outage": 0}

    def port_for(self, node: int) -> tuple[str, int]:
        """The address an agent sends a frame meant for `node` to."""
        return self._inbox[node].getsockname()

    def ports(self) -> dict[int, tuple[str, int]]:
        return {n: self.port_for(n) for n in self._inbox}

    def refresh(self, now_s: float) -> None:
        """New positions from telemetry when `refresh_s` has passed (or none were read yet)."""
        if self._positions is None or now_s - self._refreshed_at < self.refresh_s:
            return
        pos = self._positions()
        if pos is not None:
            self.medium.update(pos)
            self._refreshed_at = now_s

    def inject(self, dst: int, frame: bytes, at_s: float) -> None:
        self._push(at_s, dst, frame)

    def _push(self, at_s: float, dst: int, frame: bytes) -> None:
        self._seq += 1
        heapq.heappush(self._queue, (at_s, self._seq, dst, frame))

    def poll(self, timeout_s: float = 0.0) -> int:
        """Take every waiting datagram onto the delivery queue; returns how many. The batch
        goes to the medium in (sender, MAVLink 2 signature timestamp) order — each sender's
        send order — so the medium's draws do not depend on which socket the OS served first
        (agents that run in processes of their own send at the same time)."""
        now = self._now_s()
        self.refresh(now)
        ready, _, _ = select.select(list(self._inbox.values()), [], [], timeout_s)
        batch: list[tuple[int, int, int, int | None, int, bytes]] = []
        for sock in ready:
            dst = self._by_sock[sock.fileno()]
            while True:
                try:
                    data, addr = sock.recvfrom(MAX_DATAGRAM)
                except BlockingIOError:
                    break
                src = self._node_of.get(addr)
                batch.append((-1 if src is None else src, _stamp(data), len(batch), src, dst, data))
        batch.sort(key=lambda b: b[:3])
        for *_, src, dst, data in batch:
            self._route(src, dst, data, now)
        return len(batch)

    def _route(self, src: int | None, dst: int, data: bytes, now: float) -> None:
        if src is None:
            self.dropped["unknown_endpoint"] += 1
            return
        lost = dict(self.medium.stats.lost)
        at = self.medium.transmit(src, dst, len(data), now)
        if at is None:
            for k, v in self.medium.stats.lost.items():
                self.dropped[k] += v - lost[k]
            return
        self._push(at, dst, data)

    def next_due(self) -> float | None:
        """When the next queued frame is due (None: nothing queued)."""
        return self._queue[0][0] if self._queue else None

    def flush(self) -> float | None:
        """Send every frame that is due; returns the time the next one is due (None: none)."""
        now = self._now_s()
        while self._queue and self._queue[0][0] <= now:
            _, _, dst, frame = heapq.heappop(self._queue)
            self._out.sendto(frame, self._endpoint[dst])
            self.forwarded += 1
            self.sent_to[dst] += 1
        return self.next_due()

    def close(self) -> None:
        for s in self._inbox.values():
            s.close()
        self._out.close()


__all__ = ["Router"]
