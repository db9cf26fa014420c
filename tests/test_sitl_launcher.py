"""`skyfleet sitl` and `python -m sitl --vehicles N`: N processes at the scenario's positions,
one URL line each, clean stop on SIGTERM, lockstep faster than real time, one-line errors."""

from __future__ import annotations

import ast
import math
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from sitl_helpers import REPO, connect, free_base_port, recv, sitl_argv

from skyfleet.config import load_scenario
from skyfleet.lacnet.layout import initial_uav_positions


class Launcher:
    def __init__(self, argv: list[str], n: int, timeout_s: float = 60.0) -> None:
        self.proc = subprocess.Popen(
            argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        self.lines: list[str] = []
        q: queue.Queue = queue.Queue()
        threading.Thread(target=lambda: [q.put(x) for x in self.proc.stdout], daemon=True).start()
        deadline = time.monotonic() + timeout_s
        while len(self.lines) < n + 1 and time.monotonic() < deadline:
            try:
                self.lines.append(q.get(timeout=0.5).strip())
            except queue.Empty:
                if self.proc.poll() is not None:
                    break
        if len(self.lines) < n + 1:
            self.stop()
            raise RuntimeError(f"launcher printed {self.lines}; stderr {self.proc.stderr.read()}")

    def stop(self, sig=signal.SIGTERM) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode


def _port_free(port: int) -> bool:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", port))
        return True
    except OSError:
        return False
    finally:
        s.close()


def test_skyfleet_sitl_places_vehicles_at_the_scenario_positions_and_stops_cleanly():
    n, base = 2, free_base_port(2)
    la = Launcher(
        [
            sys.executable,
            "-m",
            "skyfleet",
            "sitl",
            "--vehicles",
            str(n),
            "--base-port",
            str(base),
            "--speedup",
            "2",
            "--scenario",
            "baseline",
            "--seed",
            "3",
        ],
        n,
    )
    try:
        urls = [ln.split()[2] for ln in la.lines[:n]]
        assert urls == [f"udpout:127.0.0.1:{base + 10 * i}" for i in range(n)]
        scenario = load_scenario("baseline")
        enu = initial_uav_positions(scenario, 3)[:n]  # vehicles 1..n fly the scenario's UAVs 1..n
        f = scenario.flight
        # WGS84 meridian and prime-vertical radii of curvature at the origin's latitude
        a, e2 = 6_378_137.0, (1 / 298.257223563) * (2 - 1 / 298.257223563)
        s2 = math.sin(math.radians(f.origin_lat_deg)) ** 2
        r_north = a * (1 - e2) / (1 - e2 * s2) ** 1.5
        r_east = a / math.sqrt(1 - e2 * s2) * math.cos(math.radians(f.origin_lat_deg))
        for i in range(n):
            conn = connect(base + 10 * i)
            assert conn.target_system == i + 1
            g = recv(conn, "GLOBAL_POSITION_INT", 3.0)
            north = math.radians(g.lat / 1e7 - f.origin_lat_deg) * r_north
            east = math.radians(g.lon / 1e7 - f.origin_lon_deg) * r_east
            # 1e-7 deg of GLOBAL_POSITION_INT is 1.1 cm; the rest is the hover's drift
            assert abs(east - enu[i, 0]) < 0.3 and abs(north - enu[i, 1]) < 0.3
            assert abs(g.relative_alt / 1000 - enu[i, 2]) < 1.0  # spawned hovering at H_n
            assert abs(g.alt / 1000 - f.origin_alt_m - enu[i, 2]) < 1.0
            hb = recv(conn, "HEARTBEAT", 3.0)
            assert hb.base_mode & 128 and hb.custom_mode == 5  # armed, LOITER
            conn.close()
    finally:
        rc = la.stop()
    assert rc == 0
    time.sleep(0.3)
    assert all(_port_free(base + 10 * i) for i in range(n)), "a vehicle outlived the launcher"


def test_python_m_sitl_lockstep_runs_faster_than_real_time_and_in_step():
    n, base = 2, free_base_port(2)
    la = Launcher(
        sitl_argv(n, base, "--lockstep", "--spawn-agl-m", "10"),
        n,
    )
    try:
        conns = [connect(base + 10 * i) for i in range(n)]
        t0 = [recv(c, "LOCAL_POSITION_NED", 3.0).time_boot_ms for c in conns]
        w0 = time.monotonic()
        time.sleep(2.0)
        t1, read_at = [], []
        for c in conns:
            while c.recv_match(blocking=False) is not None:
                pass
            t1.append(recv(c, "LOCAL_POSITION_NED", 3.0).time_boot_ms)
            read_at.append(time.monotonic())
        wall = time.monotonic() - w0
        rtf = [(b - a) / 1000 / wall for a, b in zip(t0, t1, strict=True)]
        assert min(rtf) > 1.5, rtf
        # One shared clock: the vehicles differ by a quantum (0.1 s) plus what the swarm ran
        # while the reads were in flight (at ~100x real time, 5 ms of wall is 0.5 s of sim). The
        # exact quantum rule is checked in-process in test_sitl_model.py.
        skew_allowed_ms = 500 + max(rtf) * (read_at[1] - read_at[0] + 0.01) * 1000
        assert abs(t1[0] - t1[1]) < skew_allowed_ms, (t1, skew_allowed_ms)
        for c in conns:
            c.close()
    finally:
        assert la.stop(signal.SIGINT) == 0


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--vehicles", "2", "--at", "47.4,8.5,10"], "--at given 1 times"),
        (["--vehicles", "1", "--home", "abc"], "--home"),
        (["--vehicles", "0"], "--vehicles 0"),
        (["--instance", "0", "--speedup", "-1"], "--speedup"),
        (["--vehicles", "1", "--fence", "1,2,3"], "--fence"),
    ],
)
def test_python_m_sitl_usage_errors_are_one_line(args, needle):
    r = subprocess.run(
        [sys.executable, "-m", "sitl", *args], cwd=REPO, capture_output=True, text=True, timeout=30
    )
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and needle in r.stderr, r.stderr


def test_skyfleet_sitl_usage_errors_are_one_line():
    for args in (
        ["--vehicles", "0"],
        ["--base-port", "65530", "--vehicles", "3"],
        ["--scenario", "nope"],
        ["--speedup", "0"],
    ):
        r = subprocess.run(
            [sys.executable, "-m", "skyfleet", "sitl", *args],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=30,
        )
        assert r.returncode == 2, (args, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_port_in_use_is_one_line():
    base = free_base_port(1)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", base))
    try:
        r = subprocess.run(
            [sys.executable, "-m", "sitl", "--instance", "0", "--base-port", str(base)],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=30,
        )
    finally:
        s.close()
    assert (
        r.returncode == 2
        and "cannot listen" in r.stderr
        and len(r.stderr.strip().splitlines()) == 1
    )


def test_sitl_does_not_import_skyfleet():
    for f in sorted((REPO / "sitl").rglob("*.py")):
        tree = ast.parse(f.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            assert not any(n.split(".")[0] == "skyfleet" for n in names), f"{f} imports skyfleet"
    assert Path(REPO / "sitl" / "models" / "aircraft" / "F450" / "F450.xml").exists()


def test_out_streams_to_a_listening_ground_station():
    """QGC-style: the GCS listens (udpin) and never sends first; --out makes the vehicle stream."""
    from pymavlink import mavutil

    gcs_port = free_base_port(1)
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port}")
    n, base = 2, free_base_port(2)
    la = Launcher(
        sitl_argv(n, base, "--out", f"127.0.0.1:{gcs_port}", "--speedup", "2"),
        n,
    )
    try:
        seen = set()
        end = time.monotonic() + 10
        while len(seen) < n and time.monotonic() < end:
            m = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
            if m is not None:
                seen.add(m.get_srcSystem())
        assert seen == {1, 2}
        # ...and the GCS can command through the same socket (the vehicle answers the sender).
        gcs.mav.srcSystem = 255
        gcs.target_system = 2
        gcs.mav.command_long_send(2, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0)
        ack = recv(gcs, "COMMAND_ACK", 5.0, cond=lambda m: m.get_srcSystem() == 2)
        assert ack is not None and ack.result == 3  # MAV_RESULT_UNSUPPORTED
    finally:
        assert la.stop() == 0
        gcs.close()


def test_skyfleet_sitl_argv_carries_scenario_fence_vmax_clock_and_spawn():
    import argparse

    from skyfleet.commands.sitl import add_arguments, sitl_argv

    p = argparse.ArgumentParser()
    add_arguments(p)
    args = p.parse_args(
        [
            "--vehicles",
            "3",
            "--lockstep",
            "--on-ground",
            "--set",
            "flight.v_max_mps=20",
            "--out",
            "127.0.0.1:14550",
        ]
    )
    argv = sitl_argv(args)
    assert argv[1:3] == ["-m", "sitl"] and "--lockstep" in argv and "--speedup" not in argv
    assert argv[argv.index("--v-max") + 1] == "20.0"
    f = load_scenario("baseline").flight
    fence = [float(x) for x in argv[argv.index("--fence") + 1].split(",")]
    assert fence == [f.origin_lat_deg, f.origin_lon_deg, f.area_x_m, f.area_y_m]
    ats = [argv[i + 1] for i, a in enumerate(argv) if a == "--at"]
    assert len(ats) == 3 and all(a.endswith(",0.0") for a in ats)  # --on-ground
    assert argv[argv.index("--out") + 1] == "127.0.0.1:14550"
