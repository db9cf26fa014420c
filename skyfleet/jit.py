"""The one switch for the package's compiled loops (numba), below every layer.

`compiler()` is `numba.njit(cache=True, nogil=True)` (no fastmath: IEEE-754 float64 in the
order the Python reads), or None where `SKYFLEET_JIT=0` is in the environment or numba is not
installed. A compiled loop is an ordinary Python function: with the switch off the same
function runs uncompiled, as the reference the compiled run is checked against. Read once, at
import, so the switch is a process's (a test that needs both runs the other in a subprocess).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

JIT_ENV = "SKYFLEET_JIT"
"""`SKYFLEET_JIT=0`: run every compiled loop as plain Python."""


def compiler() -> Callable[[Callable], Any] | None:
    """numba's `njit` as this package compiles with it, or None (the switch off, or no numba)."""
    if os.environ.get(JIT_ENV, "1").strip() == "0":
        return None
    try:
        import numba
    except ImportError:
        return None
    return numba.njit(cache=True, nogil=True)


def compiled(fn: Callable) -> Callable:
    """`fn` compiled, or `fn` itself with the switch off."""
    jit = compiler()
    return fn if jit is None else jit(fn)


__all__ = ["JIT_ENV", "compiled", "compiler"]
