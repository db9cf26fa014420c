"""The outside driver's side of the vehicles' lockstep clock file.

Protocol (it must stay byte-for-byte equal to the vehicles' side; `skyfleet` never imports
it, so the layout is restated here and a test checks both sides against each other):

    offset 0   8 bytes   magic b"SKYCLK01"
    offset 8   int64     count: number of vehicles N
    offset 16  float64   limit_s: cap on sim time, seconds (+inf: no cap); written by the driver
    offset 24  N float64 sim time of vehicle i, seconds (+inf once vehicle i has exited)

All little-endian; the file is memory-mapped by every party. Each vehicle writes only its own
slot and runs at most one quantum (0.1 s) ahead of the slowest, never past ``limit_s``.
Vehicles advance in ticks of `TICK_S` (1/50 s), so a vehicle capped at L stops at the last tick
at or below L.

`LockstepDriver` reads the vehicles' times and writes ``limit_s``: with it an agent steps the
whole swarm's sim time (``step``), which makes a SIL run deterministic in sim time and as fast
as the CPUs allow. `create_lockstep_file` writes a fresh file (all at 0, no cap).
"""

from __future__ import annotations

import math
import mmap
import os
import struct
import time
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

MAGIC = b"SKYCLK01"
HEADER = struct.Struct("<8sqd")
"""magic, count, limit_s."""
LIMIT_OFFSET = 16
TICK_S = 1.0 / 50.0
"""The vehicles' tick: sim times are multiples of it."""
_REACHED_TOL_S = 1e-6
_LIMIT_SLACK_S = 1e-7


def create_lockstep_file(path: str | Path, count: int, limit_s: float = math.inf) -> None:
    """Write a lockstep file for ``count`` vehicles, all at t = 0, capped at ``limit_s``."""
    if count < 1:
        raise ValueError(f"lockstep count = {count}: must be >= 1")
    data = HEADER.pack(MAGIC, count, limit_s) + struct.pack(f"<{count}d", *([0.0] * count))
    Path(path).write_bytes(data)


class LockstepDriver:
    """Read the vehicles' sim times and cap them, through the memory-mapped file at ``path``."""

    def __init__(self, path: str | Path) -> None:
        fd = os.open(str(path), os.O_RDWR)
        try:
            size = os.fstat(fd).st_size
            if size < HEADER.size:
                raise ValueError(f"{path}: {size} bytes, too short for a lockstep clock file")
            self._mm = mmap.mmap(fd, size)
        finally:
            os.close(fd)
        magic, count, _ = HEADER.unpack_from(self._mm, 0)
        if magic != MAGIC:
            self._mm.close()
            raise ValueError(f"{path}: not a lockstep clock file (magic {magic!r})")
        if count < 1 or size < HEADER.size + 8 * count:
            self._mm.close()
            raise ValueError(f"{path}: {size} bytes cannot hold {count} vehicle times")
        self.path = Path(path)
        self.count = int(count)
        self._times = struct.Struct(f"<{self.count}d")

    def times(self) -> NDArray[np.float64]:
        """Every vehicle's sim time, s (+inf for one that exited), (count,)."""
        return np.array(self._times.unpack_from(self._mm, HEADER.size), dtype=float)

    def slowest(self) -> float:
        """The slowest running vehicle's sim time, s (+inf once all have exited)."""
        return float(self.times().min())

    def limit(self) -> float:
        """The cap on sim time now in the file, s."""
        return float(struct.unpack_from("<d", self._mm, LIMIT_OFFSET)[0])

    def set_limit(self, t_s: float) -> None:
        """Let vehicles run up to sim time ``t_s`` (+inf: no cap)."""
        if math.isnan(t_s):
            raise ValueError("lockstep limit is NaN")
        struct.pack_into("<d", self._mm, LIMIT_OFFSET, t_s)

    def wait_until(self, t_s: float, timeout_s: float, poll_s: float = 0.0002) -> bool:
        """Wait (at most ``timeout_s`` of wall time) until every running vehicle reached sim
        time ``t_s``; True if they did (also when all have exited)."""
        deadline = time.monotonic() + timeout_s
        while True:
            if self.slowest() >= t_s - _REACHED_TOL_S:
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(poll_s)

    def step(self, dt_s: float, timeout_s: float = 10.0) -> bool:
        """Advance the cap by ``dt_s`` (rounded to whole ticks, at least one) from the current
        tick-aligned cap or the slowest vehicle, and wait for every vehicle to reach it."""
        base = self.limit()
        if not math.isfinite(base):
            base = self.slowest()
        if not math.isfinite(base):
            return True
        ticks = max(1, round(dt_s / TICK_S))
        target = (round(base / TICK_S) + ticks) * TICK_S
        self.set_limit(target + _LIMIT_SLACK_S)
        return self.wait_until(target, timeout_s)

    def close(self) -> None:
        self._mm.close()

    def __enter__(self) -> LockstepDriver:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


class WallClock:
    """`LockstepDriver`'s interface for vehicles that keep their own time (already running,
    or a real autopilot): sim time is wall time since creation × ``speedup`` — the rate the
    vehicles run at — and ``step`` waits for it instead of setting a cap."""

    def __init__(self, speedup: float = 1.0) -> None:
        if not speedup > 0:
            raise ValueError(f"speedup = {speedup}: must be > 0")
        self.speedup = speedup
        self._t0 = time.monotonic()

    def slowest(self) -> float:
        return (time.monotonic() - self._t0) * self.speedup

    def step(self, dt_s: float, timeout_s: float = 10.0) -> bool:
        """Wait until ``dt_s`` of sim time has passed (at once if already behind)."""
        wait = dt_s / self.speedup
        if wait > 0:
            time.sleep(min(wait, timeout_s))
        return True

    def close(self) -> None:
        pass

    def __enter__(self) -> WallClock:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


__all__ = ["HEADER", "MAGIC", "TICK_S", "LockstepDriver", "WallClock", "create_lockstep_file"]
