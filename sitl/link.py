"""The UDP link: the socket, the peer table, frame parsing and filtering, sending, and the
bad-input counters. Besides the tick loop, the only part that touches the socket or a clock."""

from __future__ import annotations

import select
import socket
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from sitl.outbox import Outbox
from sitl.signing import LinkSigning

MAX_PEERS = 16


@dataclass
class Counters:
    """Bad-input counters, reported in SYS_STATUS (errors_comm, errors_count1..3)."""

    bad_frames: int = 0
    """Malformed, truncated, bad-CRC or unknown-id frames and raw garbage (errors_comm)."""
    refused: int = 0
    """Well-formed but refused: NaN / out-of-range setpoints and parameters (errors_count1)."""
    foreign: int = 0
    """Messages addressed to another system or component, dropped (errors_count2)."""
    frames: int = 0
    """All good frames received."""
    nacks: int = 0
    """COMMAND_ACKs sent with a result other than ACCEPTED (errors_count3)."""
    unsigned_refused: int = 0
    """Frames refused by message signing: unsigned, badly signed or replayed (errors_count4;
    per reason in `Link.signing.refused`)."""


class Link:
    """Answers whoever sends to it (as ArduPilot SITL's `udpin`); telemetry goes to the peers.

    With a TCP listener (`listen_tcp`, as ArduPilot SITL's serial0 on tcp:5760) a client that
    connects is a peer too: its bytes are a stream (a frame may be cut between two reads), so
    each connection keeps its own parser; its address is ``("tcp", host, port)``."""

    def __init__(
        self,
        sock: socket.socket,
        sysid: int,
        extra_out: tuple[tuple[str, int], ...],
        wall_s: Callable[[], float],
        signing: LinkSigning | None = None,
    ) -> None:
        sock.setblocking(False)
        self.sock = sock
        self.sysid = sysid
        self.extra_out = extra_out
        self.wall_s = wall_s
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.peers: dict[tuple, float] = {}
        """Address → wall time last heard."""
        self.counters = Counters()
        self.signing = signing or LinkSigning(None, wall_s)
        self.sign_outgoing()
        self._tcp: socket.socket | None = None
        self._clients: dict[tuple, tuple[socket.socket, object]] = {}
        """("tcp", host, port) → (connection, its own stream parser)."""

    def listen_tcp(self, host: str, port: int) -> None:
        """Also take TCP connections on (host, port)."""
        srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        srv.bind((host, port))
        srv.listen(4)
        srv.setblocking(False)
        self._tcp = srv

    def sign_outgoing(self) -> None:
        """Sign what is sent with the signing key (or stop signing without one)."""
        sig = self.mav.signing
        sig.secret_key = self.signing.key
        sig.sign_outgoing = self.signing.active

    @property
    def listened_to(self) -> bool:
        """Whether anyone gets streamed telemetry (a peer or an --out destination)."""
        return bool(self.peers or self.extra_out)

    # --- receive -------------------------------------------------------------------------
    def poll(self, on_datagram: Callable[[bytes, tuple], None]) -> None:
        for _ in range(256):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. ICMP port unreachable surfaced on a later recv
                continue
            on_datagram(data, addr)
        if self._tcp is not None:
            self._poll_tcp(on_datagram)

    def _poll_tcp(self, on_data: Callable[[bytes, tuple], None]) -> None:
        assert self._tcp is not None
        while len(self._clients) < MAX_PEERS:
            try:
                conn, (host, port) = self._tcp.accept()
            except (BlockingIOError, InterruptedError):
                break
            conn.setblocking(False)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            parser = mavlink.MAVLink(None)
            parser.robust_parsing = True
            self._clients[("tcp", host, port)] = (conn, parser)
        for addr, (conn, _) in list(self._clients.items()):
            try:
                data = conn.recv(65535)
            except (BlockingIOError, InterruptedError):
                continue
            except OSError:
                data = b""
            if not data:  # the client went away
                conn.close()
                del self._clients[addr]
                self.peers.pop(addr, None)
                continue
            on_data(data, addr)

    def parse(self, data: bytes, addr: tuple = ()) -> list:
        """The frames of one datagram (never joined across datagrams), or of the next bytes of
        a TCP client's stream (kept across reads)."""
        client = self._clients.get(addr)
        if client is not None:
            try:
                return client[1].parse_buffer(data) or []  # type: ignore[attr-defined]
            except Exception:  # pymavlink raises on some corruptions even in robust mode
                self.counters.bad_frames += 1
                return []
        p = self.parser
        p.buf = bytearray()
        p.buf_index = 0
        p.expected_length = mavlink.HEADER_LEN_V1 + 2
        try:
            return p.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some corruptions even in robust mode
            self.counters.bad_frames += 1
            return []

    def accept(self, m, addr: tuple) -> bool:
        """Count `m` and say whether it is for this vehicle; its sender becomes a peer if so."""
        mtype = m.get_type()
        if mtype == "BAD_DATA" or isinstance(m, mavlink.MAVLink_unknown):
            self.counters.bad_frames += 1
            return False
        self.counters.frames += 1
        if self.signing.check(mtype, bytes(m.get_msgbuf())):
            self.counters.unsigned_refused += 1
            return False
        if m.get_srcSystem() == self.sysid and m.get_srcComponent() == 1:
            return False  # our own echo
        target = getattr(m, "target_system", 0)
        if target not in (0, self.sysid):
            self.counters.foreign += 1
            return False
        comp = getattr(m, "target_component", 0)
        if target != 0 and comp not in (0, 1) and mtype != "HEARTBEAT":
            self.counters.foreign += 1
            return False
        # only a sender that talks to this vehicle becomes a peer (telemetry goes to peers)
        self._add_peer(addr)
        return True

    def _add_peer(self, addr: tuple) -> None:
        if addr not in self.peers and len(self.peers) >= MAX_PEERS:
            oldest = min(self.peers, key=self.peers.__getitem__)
            del self.peers[oldest]
        self.peers[addr] = self.wall_s()

    # --- send ----------------------------------------------------------------------------
    def send(self, msg, addr: tuple | None = None) -> None:
        """Pack once; send to `addr`, or to every peer and --out destination."""
        if self.signing.active:
            self.mav.signing.timestamp = self.signing.outgoing_stamp()
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        dests = [addr] if addr is not None else list(self.peers) + list(self.extra_out)
        for d in dests:
            client = self._clients.get(d)
            try:
                if client is not None:
                    client[0].send(buf)  # a full buffer drops the frame, as a serial link
                else:
                    self.sock.sendto(buf, d)
            except OSError:
                pass

    def flush(self, out: Outbox) -> None:
        for msg, to in out.drain():
            self.send(msg, to)

    def wait(self, seconds: float) -> None:
        """Sleep until a datagram (or a TCP client's bytes) arrives or `seconds` pass."""
        socks = [self.sock, *(c for c, _ in self._clients.values())]
        if self._tcp is not None:
            socks.append(self._tcp)
        select.select(socks, [], [], seconds)

    def close(self) -> None:
        for conn, _ in self._clients.values():
            conn.close()
        if self._tcp is not None:
            self._tcp.close()
        self.sock.close()
