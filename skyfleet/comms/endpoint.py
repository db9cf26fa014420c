"""One agent's UDP endpoint on the inter-agent medium: signed frames out, gated frames in.

The only part of the dialect path that touches a socket. Frames go out signed by a
`FrameSigner`; every datagram that comes in passes a `FrameGate` before a message of it is
returned, so a caller never sees an unsigned, forged, replayed or unknown frame — only the
gate's per-reason counts of them.
"""

from __future__ import annotations

import select
import socket
from typing import Any

from skyfleet.comms.signing import FrameGate, FrameSigner

MAX_DATAGRAM = 65_507


class UdpEndpoint:
    """A bound UDP socket with a signer for what it sends and a gate for what it receives."""

    def __init__(
        self, signer: FrameSigner, gate: FrameGate, bind: tuple[str, int] = ("127.0.0.1", 0)
    ) -> None:
        self.signer, self.gate = signer, gate
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(bind)
        self.sock.setblocking(False)
        self.address: tuple[str, int] = self.sock.getsockname()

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
            out.extend((m, addr) for m in self.gate.feed(data))
        return out

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> UdpEndpoint:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


__all__ = ["UdpEndpoint"]
