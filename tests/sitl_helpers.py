"""Helpers for the sitl tests: start vehicle processes on free ports, talk to them with pymavlink.

Everything is real: `python -m sitl` subprocesses, UDP on 127.0.0.1, pymavlink frames.
"""

from __future__ import annotations

import os
import select
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from skyfleet.swarm.vehicles import free_base_port as swarm_free_base_port

REPO = Path(__file__).resolve().parents[1]


def sitl_argv(n: int, base: int, *extra: str) -> list[str]:
    """`python -m sitl --vehicles n --base-port base …extra` for this interpreter."""
    return [sys.executable, "-m", "sitl", "--vehicles", str(n), "--base-port", str(base), *extra]


def free_base_port(n: int = 1) -> int:
    """A base port P such that P, P+10, ... P+10(n-1) are free for UDP on 127.0.0.1."""
    return swarm_free_base_port(n)


class VehicleProcess:
    """`python -m sitl --instance 0 ...` as a subprocess; `stop()` always reaps it."""

    def __init__(
        self,
        *extra: str,
        base_port: int | None = None,
        instance: int = 0,
        speedup: float | None = 4.0,
    ) -> None:
        self.base_port = base_port if base_port is not None else free_base_port(instance + 1)
        self.port = self.base_port + 10 * instance
        argv = [
            sys.executable,
            "-m",
            "sitl",
            "--instance",
            str(instance),
            "--base-port",
            str(self.base_port),
            *extra,
        ]
        if speedup is not None:
            argv += ["--speedup", str(speedup)]
        self.proc = subprocess.Popen(
            argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        r, _, _ = select.select([self.proc.stdout], [], [], 30.0)
        line = self.proc.stdout.readline() if r else ""
        if not line:
            err = self.stop()
            raise RuntimeError(f"vehicle did not start: {err}")
        self.ready_line = line.strip()

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self) -> str:
        """Stop (SIGTERM, then SIGKILL); returns stderr."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        err = self.proc.stderr.read() if self.proc.stderr else ""
        for f in (self.proc.stdout, self.proc.stderr):
            if f:
                f.close()
        return err


STREAMED = (
    "SYS_STATUS", "EXTENDED_SYS_STATE", "HOME_POSITION", "GPS_RAW_INT", "GLOBAL_POSITION_INT",
    "LOCAL_POSITION_NED", "ATTITUDE", "VFR_HUD", "BATTERY_STATUS", "SYSTEM_TIME",
)  # fmt: skip
"""The telemetry a vehicle streams once asked (sitl's default rates)."""


def ask_for_telemetry(conn) -> None:
    """What a GCS does on connect to a stock autopilot (which streams nothing unasked):
    SET_MESSAGE_INTERVAL 0 — the default rate — for each message it reads."""
    for name in STREAMED:
        msgid = getattr(mavlink, f"MAVLINK_MSG_ID_{name}")
        ack = command(conn, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msgid, 0)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED, name


def connect(port: int, source_system: int = 255, timeout_s: float = 10.0, ask: bool = True):
    """A pymavlink GCS link to a vehicle: udpout, send a GCS heartbeat, wait for the vehicle's,
    then (`ask`) ask for its telemetry as a GCS does."""
    conn = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{port}", source_system=source_system, source_component=190
    )
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        gcs_heartbeat(conn)
        if conn.wait_heartbeat(timeout=0.5) is not None:
            conn.target_system = conn.target_system or 1
            if ask:
                ask_for_telemetry(conn)
            return conn
    raise TimeoutError(f"no heartbeat from 127.0.0.1:{port}")


def arm(conn, timeout_s: float = 15.0):
    """Arm, retrying while the vehicle is not ready yet (home, fix: a few seconds after boot),
    as a GCS operator would; returns the last COMMAND_ACK."""
    deadline = time.monotonic() + timeout_s
    while True:
        ack = command(conn, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        if (ack is not None and ack.result == 0) or time.monotonic() > deadline:
            return ack
        time.sleep(0.25)


def gcs_heartbeat(conn) -> None:
    conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)


def recv(conn, mtype, timeout_s: float = 5.0, cond=None, heartbeat: bool = True):
    """Next message of `mtype` (str or list) satisfying `cond`, keeping the GCS heartbeat going."""
    deadline = time.monotonic() + timeout_s
    last_hb = 0.0
    while time.monotonic() < deadline:
        if heartbeat and time.monotonic() - last_hb > 0.5:
            gcs_heartbeat(conn)
            last_hb = time.monotonic()
        m = conn.recv_match(type=mtype, blocking=True, timeout=0.1)
        if m is not None and (cond is None or cond(m)):
            return m
    return None


def latest(conn, mtype: str, timeout_s: float = 2.0):
    """Drain what is queued and return the newest `mtype` (waiting for one if none was queued)."""
    newest = None
    while True:
        m = conn.recv_match(blocking=False)
        if m is None:
            break
        if m.get_type() == mtype:
            newest = m
    return newest if newest is not None else recv(conn, mtype, timeout_s)


def command(conn, cmd: int, *params: float, timeout_s: float = 5.0):
    """COMMAND_LONG to sysid 1 / compid 1; returns its COMMAND_ACK (or None)."""
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(conn.target_system or 1, 1, cmd, 0, *p)
    return recv(conn, "COMMAND_ACK", timeout_s, cond=lambda m: m.command == cmd)


def set_mode(conn, custom_mode: int, timeout_s: float = 5.0):
    return command(
        conn,
        mavlink.MAV_CMD_DO_SET_MODE,
        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        custom_mode,
        timeout_s=timeout_s,
    )


def velocity_setpoint(
    conn,
    vn: float,
    ve: float,
    vd: float,
    frame: int = mavlink.MAV_FRAME_LOCAL_NED,
    target_system: int = 1,
) -> None:
    mask = 0b0000_1101_1100_0111  # use velocity only; ignore position, accel, yaw, yaw rate
    conn.mav.set_position_target_local_ned_send(
        0, target_system, 1, frame, mask, 0, 0, 0, vn, ve, vd, 0, 0, 0, 0, 0
    )


def env_without_mavlink20() -> dict:
    env = dict(os.environ)
    env.pop("MAVLINK20", None)
    return env


class SwarmProbe:
    """One UDP socket that pokes N vehicles with a GCS heartbeat every second — asking each, as
    a GCS does, for GLOBAL_POSITION_INT at 10 Hz (a stock vehicle streams nothing unasked) —
    and tallies what each sends back: heartbeats, position messages, and the vehicle clock
    (time_boot_ms)."""

    def __init__(self, base_port: int, n: int) -> None:
        self.ports = [base_port + 10 * i for i in range(n)]
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.mav = mavlink.MAVLink(None, 255, 190)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.reset()

    def reset(self) -> None:
        n = len(self.ports)
        self.heartbeats = [[] for _ in range(n)]  # wall times
        self.positions = [0] * n  # GLOBAL_POSITION_INT count
        self.first_ms: list[int | None] = [None] * n
        self.last_ms: list[int | None] = [None] * n

    def poke(self) -> None:
        hb = self.mav.heartbeat_encode(
            mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
        ).pack(self.mav)
        ask = self.mav.command_long_encode(
            0, 0, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 100_000, 0, 0, 0, 0, 0,
        ).pack(self.mav)  # fmt: skip
        for p in self.ports:
            self.sock.sendto(hb, ("127.0.0.1", p))
            self.sock.sendto(ask, ("127.0.0.1", p))

    def run(self, wall_s: float) -> None:
        end = time.monotonic() + wall_s
        next_poke = 0.0
        while (now := time.monotonic()) < end:
            if now >= next_poke:
                self.poke()
                next_poke = now + 1.0
            select.select([self.sock], [], [], 0.05)
            while True:
                try:
                    data, _ = self.sock.recvfrom(4096)
                except BlockingIOError:
                    break
                self.parser.buf, self.parser.buf_index = bytearray(), 0
                for m in self.parser.parse_buffer(data) or []:
                    i = m.get_srcSystem() - 1
                    if not 0 <= i < len(self.ports):
                        continue
                    t = m.get_type()
                    if t == "HEARTBEAT":
                        self.heartbeats[i].append(time.monotonic())
                    elif t == "GLOBAL_POSITION_INT":
                        self.positions[i] += 1
                        if self.first_ms[i] is None:
                            self.first_ms[i] = m.time_boot_ms
                        self.last_ms[i] = m.time_boot_ms

    def close(self) -> None:
        self.sock.close()


def children_of(pid: int) -> list[int]:
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except OSError:
        return []
    return [int(x) for x in text.split()]


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process, seconds (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
