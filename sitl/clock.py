"""Simulation clocks: how far a vehicle may advance its sim time.

- `WallClock(speedup)`: sim time follows the wall clock times `speedup` (1.0 = real time).
- `wall_s()` and `unix_s()`: the wall clocks a vehicle reads (monotonic, and Unix time for
  SYSTEM_TIME); a vehicle takes them as arguments so tests can drive them.
- `LockstepClock(path, index)`: N vehicles share a small memory-mapped file; each may run one
  quantum ahead of the slowest, as fast as the CPUs allow. An outside driver (an evaluation
  harness) may also cap sim time by writing `limit_s`.

Lockstep file layout (little-endian, 64-bit): magic b"SKYCLK01", int64 count, float64
limit_s (inf = no cap), then `count` float64 sim times in seconds (inf once a vehicle exits).
"""

from __future__ import annotations

import math
import mmap
import os
import struct
import time
from pathlib import Path

MAGIC = b"SKYCLK01"
_HEAD = struct.Struct("<8sqd")


def wall_s() -> float:
    """Monotonic wall time, s (link timeouts, peers, the load figure)."""
    return time.monotonic()


def unix_s() -> float:
    """Unix time, s (SYSTEM_TIME's epoch at boot)."""
    return time.time()


def create_lockstep_file(path: str | Path, count: int) -> None:
    """Write an empty lockstep file for `count` vehicles (all at t = 0, no cap)."""
    if count < 1:
        raise ValueError(f"lockstep count = {count}: must be >= 1")
    data = _HEAD.pack(MAGIC, count, math.inf) + struct.pack(f"<{count}d", *([0.0] * count))
    Path(path).write_bytes(data)


class WallClock:
    """Sim time = speedup × wall time since start (monotonic)."""

    lockstep = False

    def __init__(self, speedup: float = 1.0) -> None:
        if not (0.01 <= speedup <= 1000.0):
            raise ValueError(f"speedup = {speedup}: must be in [0.01, 1000]")
        self.speedup = speedup
        self._w0 = time.monotonic()
        self.slips = 0

    def allowed_s(self, sim_s: float) -> float:
        target = (time.monotonic() - self._w0) * self.speedup
        if target - sim_s > 0.25 * self.speedup:  # overloaded: slip instead of spiralling
            self._w0 = time.monotonic() - sim_s / self.speedup
            self.slips += 1
            target = sim_s
        return target

    def wall_wait_s(self, sim_s: float, next_sim_s: float) -> float:
        """Wall seconds until sim time `next_sim_s` is due."""
        return max(0.0, self._w0 + next_sim_s / self.speedup - time.monotonic())

    def publish(self, sim_s: float) -> None:
        pass

    def close(self) -> None:
        pass


class LockstepClock:
    """Shared sim time across processes; see the module docstring for the file layout."""

    lockstep = True
    speedup = 0.0

    def __init__(self, path: str | Path, index: int, quantum_s: float) -> None:
        fd = os.open(str(path), os.O_RDWR)
        try:
            size = os.fstat(fd).st_size
            self._mm = mmap.mmap(fd, size)
        finally:
            os.close(fd)
        magic, count, _ = _HEAD.unpack_from(self._mm, 0)
        if magic != MAGIC:
            raise ValueError(f"{path}: not a lockstep clock file (magic {magic!r})")
        if not (0 <= index < count):
            raise ValueError(f"lockstep index {index} outside the file's 0..{count - 1}")
        self.count = count
        self.index = index
        self.quantum_s = quantum_s
        self._times = struct.Struct(f"<{count}d")
        self._off = _HEAD.size
        self.slips = 0

    def allowed_s(self, sim_s: float) -> float:
        _, _, limit = _HEAD.unpack_from(self._mm, 0)
        slowest = min(self._times.unpack_from(self._mm, self._off))
        return min(limit, slowest + self.quantum_s)

    def wall_wait_s(self, sim_s: float, next_sim_s: float) -> float:
        return 0.0005

    def publish(self, sim_s: float) -> None:
        struct.pack_into("<d", self._mm, self._off + 8 * self.index, sim_s)

    def close(self) -> None:
        self.publish(math.inf)
        self._mm.close()
