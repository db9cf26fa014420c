"""The vehicle link's transports, picked from a URL through one table, in the forms pymavlink,
MAVProxy and MAVSDK write them:

- ``udpout:HOST:PORT`` or ``HOST:PORT``: send to the autopilot there first (ArduPilot SITL,
  `python -m sitl`); replies are taken from that host, whatever their source port;
- ``udpin:HOST:PORT`` or ``udp:HOST:PORT``: listen there; the autopilot sends first (a
  telemetry radio, ``--out``); replies go to whoever sent last;
- ``tcp:HOST:PORT``: connect (ArduPilot SITL's serial0 is ``tcp:127.0.0.1:5760``);
- ``serial:DEVICE[:BAUD]`` or ``/dev/…[:BAUD]``: a serial port, raw, 8N1 (default 57600 baud).

A transport moves bytes only; `stream` says whether they come as whole datagrams (UDP: one or
more frames each) or as a byte stream (TCP, serial: frames may be cut anywhere).
"""

from __future__ import annotations

import os
import select
import socket
from collections.abc import Callable

MAX_DATAGRAM = 65_535
DEFAULT_BAUD = 57_600
RCVBUF_BYTES = 1 << 22


def _host_port(rest: str, url: str) -> tuple[str, int]:
    host, _, port_text = rest.rpartition(":")
    if not host or not port_text.isdigit() or not 1 <= int(port_text) <= 65535:
        raise ValueError(f"vehicle address {url!r}: expected HOST:PORT with a port in 1..65535")
    try:
        return socket.gethostbyname(host), int(port_text)
    except OSError as err:
        raise ValueError(f"vehicle address {url!r}: unknown host {host!r}") from err


class _Udp:
    stream = False

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
        self.peer: tuple[str, int] | None = None

    def fileno(self) -> int:
        return self.sock.fileno()

    def send(self, data: bytes) -> None:
        if self.peer is None:
            return  # udpin before the autopilot has been heard: nowhere to send yet
        try:
            self.sock.sendto(data, self.peer)
        except OSError:  # e.g. ICMP unreachable while a vehicle is not up: retried by callers
            pass

    def receive(self) -> list[bytes]:
        out = []
        for _ in range(10_000):
            try:
                data, addr = self.sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                continue
            if self._take(addr):
                out.append(data)
        return out

    def _take(self, addr: tuple[str, int]) -> bool:
        raise NotImplementedError

    def close(self) -> None:
        self.sock.close()


class UdpOut(_Udp):
    """``udpout:HOST:PORT``: we send first; what comes back from that host is the vehicle's."""

    def __init__(self, url: str, rest: str) -> None:
        super().__init__()
        self.peer = _host_port(rest, url)
        self.sock.bind(("0.0.0.0", 0))
        self.sock.setblocking(False)
        self.name = f"udpout:{self.peer[0]}:{self.peer[1]}"

    def _take(self, addr: tuple[str, int]) -> bool:
        return self.peer is not None and addr[0] == self.peer[0]


class UdpIn(_Udp):
    """``udpin:HOST:PORT``: listen; the sender heard last is where replies go."""

    def __init__(self, url: str, rest: str) -> None:
        super().__init__()
        host, port = _host_port(rest, url)
        try:
            self.sock.bind((host, port))
        except OSError as err:
            self.sock.close()
            raise ValueError(f"vehicle address {url!r}: cannot listen ({err.strerror})") from err
        self.sock.setblocking(False)
        self.name = f"udpin:{host}:{port}"

    def _take(self, addr: tuple[str, int]) -> bool:
        self.peer = addr
        return True


class Tcp:
    """``tcp:HOST:PORT``: a TCP connection to the autopilot (a byte stream)."""

    stream = True

    def __init__(self, url: str, rest: str) -> None:
        host, port = _host_port(rest, url)
        self.name = f"tcp:{host}:{port}"
        try:
            self.sock = socket.create_connection((host, port), timeout=5.0)
        except OSError as err:
            raise ValueError(f"vehicle address {url!r}: cannot connect ({err})") from err
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock.setblocking(False)
        self.closed = False

    def fileno(self) -> int:
        return self.sock.fileno()

    def send(self, data: bytes) -> None:
        if self.closed:
            return
        try:
            self.sock.sendall(data)
        except BlockingIOError:
            pass  # the kernel's buffer is full: the next setpoint replaces this one anyway
        except OSError:
            self.closed = True

    def receive(self) -> list[bytes]:
        out = []
        while not self.closed:
            try:
                data = self.sock.recv(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self.closed = True
                break
            if not data:
                self.closed = True  # the autopilot closed the connection: silence
                break
            out.append(data)
        return out

    def close(self) -> None:
        self.sock.close()


class Serial:
    """``serial:DEVICE[:BAUD]`` or ``/dev/…[:BAUD]``: a raw 8N1 serial port (a byte stream)."""

    stream = True

    def __init__(self, url: str, rest: str) -> None:
        import termios
        import tty

        device, _, baud_text = rest.partition(":")
        baud = int(baud_text) if baud_text.isdigit() else DEFAULT_BAUD
        speed = getattr(termios, f"B{baud}", None)
        if not device or speed is None or (baud_text and not baud_text.isdigit()):
            raise ValueError(f"vehicle address {url!r}: expected DEVICE[:BAUD], a standard baud")
        try:
            self.fd = os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as err:
            raise ValueError(f"vehicle address {url!r}: {err.strerror}") from err
        if os.isatty(self.fd):
            tty.setraw(self.fd)
            attrs = termios.tcgetattr(self.fd)
            attrs[4] = attrs[5] = speed
            termios.tcsetattr(self.fd, termios.TCSANOW, attrs)
        self.name = f"serial:{device}:{baud}"

    def fileno(self) -> int:
        return self.fd

    def send(self, data: bytes) -> None:
        try:
            os.write(self.fd, data)
        except (BlockingIOError, OSError):
            pass

    def receive(self) -> list[bytes]:
        out = []
        while True:
            try:
                data = os.read(self.fd, 4096)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            if not data:
                break
            out.append(data)
        return out

    def close(self) -> None:
        os.close(self.fd)


Transport = UdpOut | UdpIn | Tcp | Serial

TRANSPORTS: dict[str, Callable[[str, str], Transport]] = {
    "udpout": UdpOut,
    "udpin": UdpIn,
    "udp": UdpIn,
    "tcp": Tcp,
    "serial": Serial,
}
"""URL scheme → transport."""


def split_url(url: str) -> tuple[str, str]:
    """(scheme, rest) of a vehicle URL; ``HOST:PORT`` is udpout, ``/dev/…`` serial."""
    if url.startswith("/"):
        return "serial", url
    scheme, sep, rest = url.partition(":")
    if sep and scheme in TRANSPORTS:
        return scheme, rest
    return "udpout", url


def check_url(url: str) -> str:
    """`url` if it is a vehicle URL of a known form (nothing is opened); ValueError naming it
    and what was expected otherwise."""
    scheme, rest = split_url(url)
    if scheme == "serial":
        device = rest.partition(":")[0]
        if not device:
            raise ValueError(f"vehicle address {url!r}: expected serial:DEVICE[:BAUD]")
    else:
        _host_port(rest, url)
    return url


def open_transport(url: str | tuple[str, int]) -> Transport:
    """The transport a URL (or a ``(host, port)`` pair: udpout) names; ValueError in one line
    naming the URL and what was expected."""
    if isinstance(url, tuple):
        url = f"udpout:{url[0]}:{int(url[1])}"
    scheme, rest = split_url(url)
    return TRANSPORTS[scheme](url, rest)


def wait_readable(transports: list[Transport], seconds: float) -> None:
    """Until one transport has something to read, or `seconds` pass."""
    if transports:
        select.select(transports, [], [], seconds)


__all__ = [
    "TRANSPORTS",
    "Transport",
    "check_url",
    "open_transport",
    "split_url",
    "wait_readable",
]
