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

A medium that runs as a program of its own (`skyfleet medium`) does not know the nodes'
addresses up front: its endpoints start unknown (None), `identify(addr, datagram)` names the
node a datagram from an unknown address comes from (by its MAVLink 2 signature, or None), and
the router binds that address to the node from then on (a node restarted elsewhere is bound
anew by its first genuine frame). Its ports are then fixed — `base_port` for the one source of
every delivered frame, which also takes "hello" datagrams that only bind an address, and
`base_port + 1 + j` for frames meant for node j — so a node needs only the medium's address.
Senders in `direct` (the ground gateway, whose uplink the gateway itself models) skip the A2A
model; `tap(src, dst, datagram, now)` sees every frame of a bound sender (e.g. to read its
beacons).
"""

from __future__ import annotations

import heapq
import select
import socket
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
        endpoints: dict[int, tuple[str, int] | None],
        now_s: Callable[[], float],
        *,
        positions: Callable[[], np.ndarray | None] | None = None,
        refresh_s: float = 0.5,
        host: str = "127.0.0.1",
        base_port: int = 0,
        identify: Callable[[tuple[str, int], bytes], int | None] | None = None,
        direct: frozenset[int] = frozenset(),
        tap: Callable[[int, int, bytes, float], None] | None = None,
    ) -> None:
        self.medium = medium
        self._now_s = now_s
        self._positions = positions
        self.refresh_s = refresh_s
        self._refreshed_at = -np.inf
        self._identify, self._direct, self._tap = identify, direct, tap
        self._node_of = {tuple(a): n for n, a in endpoints.items() if a is not None}
        self._endpoint = {n: a for n, a in endpoints.items() if a is not None}
        self._inbox: dict[int, socket.socket] = {}
        for n in sorted(endpoints):
            self._inbox[n] = _bound(host, base_port + 1 + n if base_port else 0)
        self._out = _bound(host, base_port)
        self._by_sock = {s.fileno(): n for n, s in self._inbox.items()}
        self._by_sock[self._out.fileno()] = -1  # hellos: bind an address, forward nothing
        self.source: tuple[str, int] = self._out.getsockname()
        """The address every delivered frame comes from: the one source an agent reads."""
        self._queue: list[tuple[float, int, int, bytes]] = []
        self._seq = 0
        self.forwarded = 0
        self.dropped = {"unknown_endpoint": 0, "range": 0, "outage": 0}
        self.bound = 0
        """Addresses bound to a node by `identify` so far."""

    def bind(self, node: int, addr: tuple[str, int]) -> None:
        """From now on datagrams from `addr` are `node`'s, and frames for it go there."""
        old = self._endpoint.get(node)
        if old is not None:
            self._node_of.pop(old, None)
        self._node_of[addr] = node
        self._endpoint[node] = addr
        self.bound += 1

    def address_of(self, node: int) -> tuple[str, int] | None:
        return self._endpoint.get(node)

    def send_now(self, node: int, frame: bytes) -> bool:
        """Hand `frame` to `node` at once, outside the medium (False: its address is unknown)."""
        addr = self._endpoint.get(node)
        if addr is not None:
            self._out.sendto(frame, addr)
        return addr is not None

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
        socks = list(self._inbox.values())
        if self._identify is not None:
            socks.append(self._out)
        ready, _, _ = select.select(socks, [], [], timeout_s)
        batch: list[tuple[int, int, int, int | None, int, bytes]] = []
        for sock in ready:
            dst = self._by_sock[sock.fileno()]
            while True:
                try:
                    data, addr = sock.recvfrom(MAX_DATAGRAM)
                except (BlockingIOError, ConnectionRefusedError):
                    break
                src = self._node_of.get(addr)
                if src is None and self._identify is not None:
                    src = self._identify(addr, data)
                    if src is not None:
                        self.bind(src, addr)
                if dst < 0:
                    continue
                batch.append((-1 if src is None else src, _stamp(data), len(batch), src, dst, data))
        batch.sort(key=lambda b: b[:3])
        for *_, src, dst, data in batch:
            self._route(src, dst, data, now)
        return len(batch)

    def _route(self, src: int | None, dst: int, data: bytes, now: float) -> None:
        if src is None:
            self.dropped["unknown_endpoint"] += 1
            return
        if self._tap is not None:
            self._tap(src, dst, data, now)
        if src in self._direct:
            self._push(now, dst, data)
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
            addr = self._endpoint.get(dst)
            if addr is None:  # not heard from yet (a medium of its own)
                self.dropped["unbound"] = self.dropped.get("unbound", 0) + 1
                continue
            try:
                self._out.sendto(frame, addr)
            except OSError:  # the node is gone (its port refuses): as a frame lost
                self.dropped["unbound"] = self.dropped.get("unbound", 0) + 1
                continue
            self.forwarded += 1
        return self.next_due()

    def close(self) -> None:
        for s in self._inbox.values():
            s.close()
        self._out.close()


def _bound(host: str, port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
    s.bind((host, port))
    s.setblocking(False)
    return s


__all__ = ["Router"]
