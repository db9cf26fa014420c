"""The issue's swarm check (slow): 20 vehicles in real time on this machine, each keeping 1 Hz
heartbeats and >= 10 Hz GLOBAL_POSITION_INT. CPU use and the lockstep real-time factor are
measured by benchmarks/sitl_swarm.py (figures, not asserts)."""

from __future__ import annotations

import signal
import subprocess

import pytest
from sitl_helpers import REPO, SwarmProbe, free_base_port, sitl_argv


@pytest.mark.slow
def test_20_vehicles_real_time_heartbeats_and_position_rates():
    n = 20
    base = free_base_port(n)
    p = subprocess.Popen(
        sitl_argv(n, base, "--spawn-agl-m", "20", "--spacing-m", "60"),
        cwd=REPO,
        stdout=subprocess.PIPE,
        text=True,
    )
    probe = SwarmProbe(base, n)
    try:
        lines = [p.stdout.readline() for _ in range(n + 1)]
        assert all(lines), lines
        probe.run(3.0)
        probe.reset()
        probe.run(10.0)
    finally:
        p.send_signal(signal.SIGTERM)
        assert p.wait(20) == 0
        probe.close()
    for i in range(n):
        beats = probe.heartbeats[i]
        gaps = [b - a for a, b in zip(beats, beats[1:], strict=False)]
        assert len(beats) >= 9 and max(gaps) < 1.5, (i + 1, len(beats), max(gaps, default=None))
        assert probe.positions[i] >= 95, (i + 1, probe.positions[i])
        sim_s = (probe.last_ms[i] - probe.first_ms[i]) / 1000
        assert sim_s > 9.0, (i + 1, sim_s)  # kept real time
