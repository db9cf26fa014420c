"""A dependency-free progress bar on stderr."""

from __future__ import annotations

import sys
import time


class Progress:
    def __init__(self, total: int, unit: str, enabled: bool = True, stream=None) -> None:
        self.total, self.unit, self.enabled = total, unit, enabled
        self.stream = stream or sys.stderr
        self.n = 0
        self.t0 = time.perf_counter()
        self._last = 0.0

    def update(self, k: int = 1) -> None:
        self.n += k
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self._last < 0.2 and self.n < self.total:
            return
        self._last = now
        frac = self.n / max(self.total, 1)
        rate = self.n / max(now - self.t0, 1e-9)
        eta = (self.total - self.n) / max(rate, 1e-9)
        bar = "#" * int(30 * frac)
        self.stream.write(
            f"\r[{bar:<30}] {self.n}/{self.total} {self.unit} {rate:,.0f}/s eta {eta:5.1f}s"
        )
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()
