"""The swarm's vehicles: N `python -m sitl` processes on one lockstep clock file.

skyfleet never imports `sitl`: it starts vehicle processes by their command line, one per
aircraft — instance i listens on UDP base_port + 10·i, spawns over the scenario's start
position i (WGS-84 from the scenario's origin, `flight.geo`), armed and hovering at that
position's altitude, inside the scenario's area as geofence and under v_max — and speaks only
MAVLink to them. Their clock is the lockstep file (`flight.lockstep`): the swarm's driver caps
their sim time, so they run exactly as fast as the swarm can follow.
"""

from __future__ import annotations

import os
import random
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from skyfleet.config import Scenario
from skyfleet.flight.geo import enu_to_geodetic


def free_base_port(n: int, rng: random.Random | None = None, stride: int = 10) -> int:
    """A base port P with P, P + stride, …, P + stride (n − 1) free for UDP on 127.0.0.1 (the
    vehicles' ports 10 apart; a medium's, `stride` 1, side by side)."""
    rng = rng or random.Random()
    for _ in range(200):
        base = rng.randrange(20000, 60000 - stride * n)
        socks: list[socket.socket] = []
        try:
            for i in range(n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", base + stride * i))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError(f"no free range of {n} UDP ports on 127.0.0.1")


def vehicle_argv(
    sc: Scenario,
    i: int,
    pos_enu_m: np.ndarray,
    base_port: int,
    clock: Path | float,
    autopilot: str,
    key_file: Path | None = None,
) -> list[str]:
    """Vehicle i's command line; its clock is the lockstep file `clock` (a path), or its own
    wall clock at `clock` × real time (a number)."""
    f = sc.flight
    east, north, up = (float(x) for x in pos_enu_m)
    lat, lon, alt = enu_to_geodetic(
        east, north, 0.0, f.origin_lat_deg, f.origin_lon_deg, f.origin_alt_m
    )
    argv = [sys.executable, "-m", "sitl", "--instance", str(i), "--base-port", str(base_port)]
    argv += ["--home", f"{lat!r},{lon!r},{alt!r}", "--spawn-agl-m", repr(up)]
    argv += ["--fence", f"{f.origin_lat_deg!r},{f.origin_lon_deg!r},{f.area_x_m!r},{f.area_y_m!r}"]
    argv += ["--v-max", repr(float(f.v_max_mps))]
    # the vehicles are configured for the scenario, as a user sets up an autopilot: their guided
    # speed cap is the scenario's v_max (the stock 10 m/s / 12 m/s would slow the fleet down)
    cap = (
        f"WPNAV_SPEED={f.v_max_mps * 100.0!r}"
        if autopilot != "px4"
        else f"MPC_XY_VEL_MAX={f.v_max_mps!r}"
    )
    argv += ["--param", cap]
    if isinstance(clock, Path):
        argv += ["--lockstep-file", str(clock), "--lockstep-index", str(i)]
    else:
        argv += ["--speedup", repr(float(clock))]
    if autopilot != "ardupilot":
        argv += ["--autopilot", autopilot]
    if key_file is not None:
        argv += ["--signing-key", str(key_file)]
    return argv


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of a running process (NaN where /proc cannot say)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def die_with_parent() -> None:
    """In the child, before exec: on Linux, SIGTERM when the swarm's process dies, however it
    dies (a kill -9 leaves no vehicle or program behind); elsewhere nothing."""
    if sys.platform.startswith("linux"):
        import ctypes

        PR_SET_PDEATHSIG = 1
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


class VehicleProcesses:
    """Start, watch and stop the N vehicle processes (a context manager)."""

    def __init__(
        self,
        sc: Scenario,
        pos_enu_m: np.ndarray,
        clock: Path | float,
        *,
        base_port: int | None = None,
        autopilot: str = "ardupilot",
        ready_timeout_s: float = 60.0,
        signed: bool = True,
        run_dir: Path | None = None,
    ) -> None:
        """`clock`: the lockstep file (the driver caps their time), or a speed-up (their own
        clocks at that multiple of real time). Keys and logs go to `run_dir` (default: the
        lockstep file's directory)."""
        self.n = int(pos_enu_m.shape[0])
        self.base_port = free_base_port(self.n) if base_port is None else base_port
        self.signing_keys: list[bytes] | None = (
            [os.urandom(32) for _ in range(self.n)] if signed else None
        )
        """Each vehicle's own MAVLink 2 signing key, fresh from the OS CSPRNG (None: the
        vehicles are unsigned)."""
        self.log_dir = Path(run_dir) if run_dir is not None else Path(clock).parent  # type: ignore[arg-type]
        """Each vehicle's stderr goes to vehicleN.log here (its key file too)."""
        key_files = [self._key_file(i) for i in range(self.n)] if signed else None
        self.argv = [
            vehicle_argv(
                sc, i, pos_enu_m[i], self.base_port, clock, autopilot,
                None if key_files is None else key_files[i],
            )
            for i in range(self.n)
        ]  # fmt: skip
        self.ready_timeout_s = ready_timeout_s
        self.procs: list[subprocess.Popen] = []
        self._logs: list = []

    def _key_file(self, i: int) -> Path:
        """Vehicle i's key, written in the run's private temporary directory, readable by the
        owner only."""
        assert self.signing_keys is not None
        path = self.log_dir / f"vehicle{i + 1}.key"
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "wb") as f:
            f.write(self.signing_keys[i])
        return path

    @property
    def addresses(self) -> list[tuple[str, int]]:
        return [("127.0.0.1", self.base_port + 10 * i) for i in range(self.n)]

    def start(self) -> None:
        logs = Path(self.log_dir)
        logs.mkdir(parents=True, exist_ok=True)
        for i, argv in enumerate(self.argv):
            err = (logs / f"vehicle{i + 1}.log").open("w")
            self._logs.append(err)
            self.procs.append(
                subprocess.Popen(
                    argv,
                    stdout=subprocess.PIPE,  # one ready line, then nothing
                    stderr=err,
                    stdin=subprocess.DEVNULL,
                    text=True,
                    start_new_session=True,  # a terminal's Ctrl-C reaches the swarm, not them
                    preexec_fn=die_with_parent,
                )
            )
        deadline = time.monotonic() + self.ready_timeout_s
        for i, p in enumerate(self.procs):
            line = p.stdout.readline() if p.stdout else ""
            if not line.startswith("vehicle ") or time.monotonic() > deadline:
                self.stop()
                log = (Path(self.log_dir) / f"vehicle{i + 1}.log").read_text()[-500:]
                raise RuntimeError(f"vehicle {i + 1} did not start: {(line + log).strip()}")

    def cpu_s(self) -> list[float]:
        """CPU seconds (user + system) each vehicle process has used so far (Linux /proc)."""
        return [cpu_seconds(p.pid) for p in self.procs]

    def dead(self) -> list[int]:
        """Indices of vehicles whose process has exited."""
        return [i for i, p in enumerate(self.procs) if p.poll() is not None]

    def stop(self, grace_s: float = 5.0) -> None:
        for p in self.procs:
            if p.poll() is None:
                os.kill(p.pid, signal.SIGTERM)
        end = time.monotonic() + grace_s
        for p in self.procs:
            try:
                p.wait(max(0.0, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
            if p.stdout:
                p.stdout.close()
        for f in self._logs:
            f.close()
        self.procs, self._logs = [], []

    def __enter__(self) -> VehicleProcesses:
        self.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.stop()


__all__ = ["VehicleProcesses", "free_base_port", "vehicle_argv"]
