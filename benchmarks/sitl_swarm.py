"""20 sitl vehicles on this machine: real-time health and CPU, then the lockstep real-time factor.

    .venv/bin/python benchmarks/sitl_swarm.py [--vehicles 20] [--seconds 20]

Prints figures only (no timed asserts). Real time: per-vehicle heartbeat rate and largest gap,
GLOBAL_POSITION_INT rate, CPU per vehicle (% of one core) and in total. Lockstep: sim seconds
per wall second, slowest and fastest vehicle. Vehicles hover at 20 m (controller running) and
stream the default telemetry to one probe socket that also sends them GCS heartbeats.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from sitl_helpers import (  # noqa: E402
    SwarmProbe,
    children_of,
    cpu_seconds,
    free_base_port,
    sitl_argv,
)


def _launch(n: int, base: int, clock: list[str]) -> subprocess.Popen:
    p = subprocess.Popen(
        sitl_argv(n, base, "--spawn-agl-m", "20", "--spacing-m", "60", *clock),
        cwd=ROOT,
        stdout=subprocess.PIPE,
        text=True,
    )
    for _ in range(n + 1):
        p.stdout.readline()
    return p


def _stop(p: subprocess.Popen) -> None:
    p.send_signal(signal.SIGTERM)
    try:
        p.wait(20)
    except subprocess.TimeoutExpired:
        p.kill()


def realtime(n: int, seconds: float) -> None:
    base = free_base_port(n)
    p = _launch(n, base, ["--speedup", "1"])
    probe = SwarmProbe(base, n)
    try:
        probe.run(3.0)  # warm up: every vehicle has a peer and is streaming
        probe.reset()
        kids = children_of(p.pid)
        cpu0 = {k: cpu_seconds(k) for k in kids}
        w0 = time.monotonic()
        load0 = os.getloadavg()[0]
        probe.run(seconds)
        wall = time.monotonic() - w0
        cpu = {k: (cpu_seconds(k) - cpu0[k]) / wall * 100 for k in kids}
    finally:
        _stop(p)
        probe.close()
    hb_rates = [len(h) / wall for h in probe.heartbeats]
    gaps = [
        max((b - a for a, b in zip(h, h[1:], strict=False)), default=float("inf"))
        for h in probe.heartbeats
    ]
    pos_rates = [c / wall for c in probe.positions]
    print(
        f"real time, {n} vehicles, {wall:.1f} s wall (load average before: {load0:.2f}, "
        f"{os.cpu_count()} CPUs):"
    )
    print(
        f"  heartbeat  Hz per vehicle: min {min(hb_rates):.2f}  max {max(hb_rates):.2f}; "
        f"largest gap {max(gaps):.2f} s"
    )
    print(
        f"  GLOBAL_POSITION_INT Hz per vehicle: min {min(pos_rates):.1f}  max {max(pos_rates):.1f}"
    )
    sim = [(b - a) / 1000 / wall for a, b in zip(probe.first_ms, probe.last_ms, strict=True)]
    print(f"  sim/wall per vehicle: min {min(sim):.3f}  max {max(sim):.3f}")
    vals = sorted(cpu.values())
    print(
        f"  CPU per vehicle (% of one core): min {vals[0]:.1f}  median {vals[len(vals) // 2]:.1f}  "
        f"max {vals[-1]:.1f}; total {sum(vals):.0f}% of one core = "
        f"{sum(vals) / os.cpu_count():.0f}% "
        f"of the machine"
    )


def lockstep(n: int, seconds: float) -> None:
    base = free_base_port(n)
    p = _launch(n, base, ["--lockstep"])
    probe = SwarmProbe(base, n)
    try:
        probe.run(2.0)
        probe.reset()
        w0 = time.monotonic()
        probe.run(seconds)
        wall = time.monotonic() - w0
        kids = children_of(p.pid)
        cpu_total = sum(cpu_seconds(k) for k in kids)
    finally:
        _stop(p)
        probe.close()
    rtf = [
        (b - a) / 1000 / wall
        for a, b in zip(probe.first_ms, probe.last_ms, strict=True)
        if a is not None and b is not None
    ]
    print(f"lockstep, {n} vehicles, {wall:.1f} s wall:")
    print(
        f"  real-time factor: slowest {min(rtf):.2f}x  fastest {max(rtf):.2f}x "
        f"(sim seconds per wall second)"
    )
    print(f"  vehicles' CPU since start: {cpu_total:.1f} s")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=20)
    ap.add_argument("--seconds", type=float, default=20.0)
    args = ap.parse_args()
    realtime(args.vehicles, args.seconds)
    lockstep(args.vehicles, args.seconds)
    return 0


if __name__ == "__main__":
    sys.exit(main())
