"""One agent's UDP endpoint on the inter-agent medium: signed frames out, gated frames in.

The only part of the dialect path that touches a socket. Frames go out signed by a
`FrameSigner`; every datagram that comes in passes a `FrameGate` before a message of it is
returned, so a caller never sees an unsigned, forged, replayed or unknown frame — only the
gate's per-reason counts of them. Only the medium talks to an agent: once `accept_from` is set
(the router's sending address), a datagram from any other source is dropped unread and counted
(``foreign_source``), so nothing can skip the medium's range and outage, and every read drains
the socket, so a flood from outside cannot hold a genuine frame's place in it.
"""

from __future__ import annotations

import select
import socket
from typing import Any

from skyfleet.comms.signing import FrameGate, FrameSigner

MAX_DATAGRAM = 65_507
RCVBUF_BYTES = 1 << 22
"""Receive buffer asked of the kernel (it caps it at net.core.rmem_max)."""


class UdpEndpoint:
    """A bound UDP socket with a signer for what it sends and a gate for what it receives."""

    def __init__(
        self, signer: FrameSigner, gate: FrameGate, bind: tuple[str, int] = ("127.0.0.1", 0)
    ) -> None:
        self.signer, self.gate = signer, gate
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
        self.sock.bind(bind)
        self.sock.setblocking(False)
        self.address: tuple[str, int] = self.sock.getsockname()
        self.accept_from: tuple[str, int] | None = None
        """The only source taken (the medium's router); None: every source (a bare link)."""
        self.dropped = {"foreign_source": 0}

    def send(self, msg: Any, to: tuple[str, int]) -> bytes:
        """Sign `msg`, send it to `to` as one datagram; returns the frame sent."""
        frame = self.signer.pack(msg)
        self.sock.sendto(frame, to)
        return frame

    def receive(self, timeout_s: float = 0.0) -> list[tuple[Any, tuple[str, int]]]:
        """(message, sender address) of every datagram waiting (or arriving within
        `timeout_s`) whose frames pass the gate."""
        out: list[tuple[Any, tuple[str, int]]] = []
        ready, _, _ = select.select([self.sock], [], [], timeout_s)
        while ready:
            try:
                data, addr = self.sock.recvfrom(MAX_DATAGRAM)
            except BlockingIOError:
                break
            if self.from_medium(addr):
                out.extend((m, addr) for m in self.gate.feed(data))
        return out

    def from_medium(self, addr: tuple[str, int]) -> bool:
        """Whether a datagram from `addr` may be read (counted as foreign if not)."""
        if self.accept_from is None or addr == self.accept_from:
            return True
        self.dropped["foreign_source"] += 1
        return False

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> UdpEndpoint:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


__all__ = ["UdpEndpoint"]
