"""Start N vehicle processes, print one connection line per vehicle, stop them all on a signal."""

from __future__ import annotations

import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from sitl.clock import create_lockstep_file


@dataclass(frozen=True)
class Spawn:
    """Where one vehicle starts: geodetic point, terrain altitude AMSL, height above it."""

    lat_deg: float
    lon_deg: float
    ground_alt_m: float
    agl_m: float


def vehicle_argv(
    i: int,
    s: Spawn,
    base_port: int,
    host: str,
    speedup: float,
    lockstep_file: str | None,
    fence: str | None,
    v_max_mps: float,
    physics_hz: float,
    outs: tuple[str, ...] = (),
    autopilot: str = "ardupilot",
    signing_key_file: str | None = None,
    stream_all: bool = False,
    params: tuple[str, ...] = (),
) -> list[str]:
    argv = [
        sys.executable,
        "-m",
        "sitl",
        "--instance",
        str(i),
        "--base-port",
        str(base_port),
        "--host",
        host,
        "--home",
        f"{s.lat_deg!r},{s.lon_deg!r},{s.ground_alt_m!r}",
        "--spawn-agl-m",
        repr(s.agl_m),
        "--v-max",
        repr(v_max_mps),
        "--physics-hz",
        repr(physics_hz),
        "--autopilot",
        autopilot,
    ]
    if lockstep_file:
        argv += ["--lockstep-file", lockstep_file, "--lockstep-index", str(i)]
    else:
        argv += ["--speedup", repr(speedup)]
    if fence:
        argv += ["--fence", fence]
    for o in outs:
        argv += ["--out", o]
    if signing_key_file:
        argv += ["--signing-key", signing_key_file]
    if stream_all:
        argv.append("--stream-all")
    for p in params:
        argv += ["--param", p]
    return argv


def launch(
    spawns: list[Spawn],
    base_port: int = 14550,
    host: str = "127.0.0.1",
    speedup: float = 1.0,
    lockstep: bool = False,
    fence: str | None = None,
    v_max_mps: float = 25.0,
    physics_hz: float = 250.0,
    outs: tuple[str, ...] = (),
    autopilot: str = "ardupilot",
    signing_key_file: str | None = None,
    stream_all: bool = False,
    params: tuple[str, ...] = (),
    out=sys.stdout,
    ready_timeout_s: float = 60.0,
) -> int:
    """Run until SIGINT/SIGTERM or until a vehicle dies; returns the exit status."""
    tmp = tempfile.TemporaryDirectory(prefix="sitl-")
    clock_file = None
    if lockstep:
        clock_file = str(Path(tmp.name) / "lockstep.clock")
        create_lockstep_file(clock_file, len(spawns))
    stop = {"sig": None}

    def on_signal(signum, _frame):
        stop["sig"] = signum

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    procs: list[subprocess.Popen] = []
    try:
        for i, s in enumerate(spawns):
            argv = vehicle_argv(
                i,
                s,
                base_port,
                host,
                speedup,
                clock_file,
                fence,
                v_max_mps,
                physics_hz,
                outs,
                autopilot,
                signing_key_file,
                stream_all,
                params,
            )
            procs.append(_spawn(argv))
        if not _announce(procs, out, time.monotonic() + ready_timeout_s):
            return 1
        mode = "lockstep" if lockstep else f"speed-up {speedup:g}x"
        print(
            f"sitl: {len(procs)} vehicle(s) running ({mode}); Ctrl-C or SIGTERM stops them",
            file=out,
            flush=True,
        )
        return _supervise(procs, stop)
    finally:
        _stop_all(procs)
        for s, h in old.items():
            signal.signal(s, h)
        tmp.cleanup()


def _spawn(argv: list[str]) -> subprocess.Popen:
    # Children ignore SIGINT (a terminal's Ctrl-C reaches the whole group): the
    # launcher decides when they stop, with SIGTERM.
    return subprocess.Popen(
        argv,
        stdout=subprocess.PIPE,
        stdin=subprocess.DEVNULL,
        preexec_fn=_ignore_sigint,
        text=True,
    )


def _announce(procs: list[subprocess.Popen], out, deadline: float) -> bool:
    """Print each vehicle's ready line; False (and a message) if one fails to start."""
    for i, p in enumerate(procs):
        line = _read_ready(p, deadline)
        if line is None:
            print(
                f"sitl: vehicle {i + 1} failed to start (exit status {p.poll()})",
                file=sys.stderr,
            )
            return False
        print(line, file=out, flush=True)
    return True


def _supervise(procs: list[subprocess.Popen], stop: dict) -> int:
    """Wait for a signal (0) or a vehicle's death (1)."""
    while stop["sig"] is None:
        for i, p in enumerate(procs):
            if p.poll() is not None:
                print(
                    f"sitl: vehicle {i + 1} exited with status {p.returncode}; stopping all",
                    file=sys.stderr,
                )
                return 1
        time.sleep(0.2)
    return 0


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _read_ready(p: subprocess.Popen, deadline: float) -> str | None:
    """The vehicle prints one line once its socket is bound; None if it dies or times out."""
    import select

    assert p.stdout is not None
    while time.monotonic() < deadline:
        r, _, _ = select.select([p.stdout], [], [], 0.2)
        if r:
            line = p.stdout.readline()
            if not line:
                return None
            return line.rstrip("\n")
        if p.poll() is not None:
            return None
    return None


def _stop_all(procs: list[subprocess.Popen], grace_s: float = 5.0) -> None:
    for p in procs:
        if p.poll() is None:
            try:
                p.send_signal(signal.SIGTERM)
            except ProcessLookupError:
                pass
    end = time.monotonic() + grace_s
    for p in procs:
        try:
            p.wait(timeout=max(0.0, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
        if p.stdout:
            p.stdout.close()
