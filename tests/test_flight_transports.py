"""The vehicle link's transports (`skyfleet.flight.transports`): URL forms, a serial port (a
pseudo-terminal stands for the device), udpin answering whoever sent last, and one-line
errors for bad URLs."""

from __future__ import annotations

import os
import socket
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from skyfleet.flight.transports import Serial, Tcp, UdpIn, UdpOut, check_url, open_transport


def _free_udp() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _frame(sysid: int) -> bytes:
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
    return bytes(mavlink2.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3).pack(mav))


def _read(t, timeout_s: float = 2.0) -> bytes:
    end, got = time.monotonic() + timeout_s, b""
    while time.monotonic() < end:
        got += b"".join(t.receive())
        if got:
            return got
        time.sleep(0.01)
    return got


@pytest.mark.parametrize(
    ("url", "kind"),
    [
        ("udpout:127.0.0.1:14550", UdpOut),
        ("127.0.0.1:14550", UdpOut),
        (("127.0.0.1", 14550), UdpOut),
        ("udpin:127.0.0.1:{port}", UdpIn),
        ("udp:127.0.0.1:{port}", UdpIn),
    ],
)
def test_url_forms_pick_their_transport(url, kind):
    t = open_transport(url.format(port=_free_udp()) if isinstance(url, str) else url)
    try:
        assert isinstance(t, kind)
    finally:
        t.close()


def test_a_serial_port_carries_frames_both_ways():
    master, slave = os.openpty()
    t = open_transport(f"serial:{os.ttyname(slave)}:115200")
    try:
        assert isinstance(t, Serial) and t.stream and t.name.endswith(":115200")
        frame = _frame(7)
        os.write(master, frame[:5])  # a frame cut in two reads
        os.write(master, frame[5:])
        assert _read(t) == frame
        t.send(_frame(9))
        assert os.read(master, 64) == _frame(9)
    finally:
        t.close()
        os.close(master)
        os.close(slave)


def test_udpin_replies_to_whoever_sent_last_and_udpout_takes_its_host_any_port():
    t = open_transport(f"udpin:127.0.0.1:{_free_udp()}")
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", 0))
    vehicle.settimeout(2.0)
    out = open_transport(f"udpout:127.0.0.1:{vehicle.getsockname()[1]}")
    other_port = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other_port.bind(("127.0.0.1", 0))
    other_host = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other_host.bind(("127.0.0.2", 0))
    try:
        t.send(b"nobody yet")  # before the autopilot has been heard: dropped, no error
        vehicle.sendto(_frame(1), t.sock.getsockname())
        assert _read(t) == _frame(1)
        t.send(b"reply")
        assert vehicle.recvfrom(64) == (b"reply", t.sock.getsockname())
        out.send(b"first")
        assert vehicle.recvfrom(64)[0] == b"first"
        here = out.sock.getsockname()[1]
        other_port.sendto(_frame(2), ("127.0.0.1", here))  # the vehicle's host, another port
        other_host.sendto(_frame(3), ("127.0.0.1", here))  # another host
        assert _read(out) == _frame(2) and _read(out, 0.3) == b""
    finally:
        for s in (t, out, vehicle, other_port, other_host):
            s.close()


def test_tcp_connects_and_reads_a_stream():
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    t = open_transport(f"tcp:127.0.0.1:{srv.getsockname()[1]}")
    conn, _ = srv.accept()
    try:
        assert isinstance(t, Tcp) and t.stream
        conn.sendall(_frame(3))
        assert _read(t) == _frame(3)
        t.send(b"abc")
        assert conn.recv(16) == b"abc"
        conn.close()
        _read(t, 0.5)
        assert t.closed  # the autopilot went away: silence, not an error
    finally:
        t.close()
        srv.close()


@pytest.mark.parametrize(
    ("url", "why"),
    [
        ("nowhere", "expected HOST:PORT"),
        ("udpout:127.0.0.1:70000", "port in 1..65535"),
        ("tcp:no.such.host.invalid:5760", "unknown host"),
        ("serial:", "expected serial:DEVICE"),
    ],
)
def test_bad_urls_are_one_line(url, why):
    with pytest.raises(ValueError, match=why):
        check_url(url)
    with pytest.raises(ValueError):
        open_transport("serial:/nonexistent/tty:57600")
