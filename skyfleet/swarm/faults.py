"""The fault rules of one aircraft's agent on its autopilot (`skyfleet fly`, and a node's
flight): what happened — the vehicle link's silence, the take-over watch's verdict, the mesh's
silence, each decision's output — in; what to do — fly, hold, land — out. Pure: no I/O."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

FLY, HOLD, LAND = "fly", "hold", "land"
LINK_TIMEOUT_S = 1.0
"""No telemetry for this long, on the vehicle's clock and on the wall clock both, is a lost
link (both, as the vehicles' own link timeouts: an accelerated vehicle is not declared lost by a
stall shorter than a wall second)."""
LINK_GIVE_UP_WALL_S = 30.0
"""A link lost this long (wall) is not waited for any more: land blind."""
MESH_SLOTS = 3
"""No beacon for this many slots is a lost mesh."""
BAD_OUTPUT_LIMIT = 3
"""Consecutive bad actor outputs after which the flight ends (each one holds its slot)."""


@dataclass
class FaultMonitor:
    """The fault rules, as a state machine fed what happened; `action()` says what to do.

    - lost link (telemetry silent > `link_timeout_s` on both clocks): HOLD while it lasts —
      nothing new is decided, the velocity is zero at once — then LAND once it returns (or
      after `give_up_wall_s` without it);
    - bad actor output: HOLD for that slot; `bad_limit` in a row: LAND;
    - lost mesh (no beacon for `mesh_timeout_s`, when a mesh is watched): LAND;
    - the vehicle taken over (it left the guided mode, `flight.mavlink_fleet.ModeWatch`): HOLD
      while it may still come back, LAND once the watch gives it up (or at once if it disarmed).
    """

    link_timeout_s: float = LINK_TIMEOUT_S
    mesh_timeout_s: float | None = None
    bad_limit: int = BAD_OUTPUT_LIMIT
    give_up_wall_s: float = LINK_GIVE_UP_WALL_S
    faults: list[dict[str, Any]] = field(default_factory=list)
    link_lost: bool = False
    link_returned: bool = False
    gave_up: bool = False
    mesh_lost: bool = False
    bad_run: int = 0
    vehicle_held: bool = False
    vehicle_lost: bool = False

    def link(self, silent_wall_s: float, rate: float, at_s: float) -> None:
        """Telemetry has been silent ``silent_wall_s`` wall s; the vehicle runs ``rate``
        vehicle s per wall s."""
        lost = silent_wall_s > self.link_timeout_s * max(1.0, 1.0 / max(rate, 1e-9))
        if lost and not self.link_lost:
            self._fault("lost_link", at_s)
        if not lost and self.link_lost:
            self.link_returned = True
        self.link_lost = lost
        self.gave_up = self.gave_up or (lost and silent_wall_s > self.give_up_wall_s)

    def mesh(self, silent_s: float, at_s: float) -> None:
        """No beacon for ``silent_s`` of the agent's time."""
        if self.mesh_timeout_s is not None and silent_s > self.mesh_timeout_s:
            if not self.mesh_lost:
                self._fault("lost_mesh", at_s)
            self.mesh_lost = True

    def vehicle(
        self, held: bool, lost: bool, new_faults: list[dict[str, Any]], at_s: float
    ) -> None:
        """The take-over watch's verdict on the vehicle, and the faults it noticed since."""
        for f in new_faults:
            self._fault(str(f["kind"]), at_s, f"mode {f['mode']}" if "mode" in f else None)
        self.vehicle_held, self.vehicle_lost = held, lost

    def output(self, problem: str | None, at_s: float) -> None:
        """One decision's output: None if usable, else what is wrong with it."""
        if problem is None:
            self.bad_run = 0
            return
        self.bad_run += 1
        self._fault("bad_output", at_s, problem)

    def action(self) -> str:
        if self.gave_up or self.vehicle_lost:
            return LAND
        if self.link_lost or self.vehicle_held:
            return HOLD
        if self.link_returned or self.mesh_lost or self.bad_run >= self.bad_limit:
            return LAND
        return HOLD if self.bad_run else FLY

    def _fault(self, kind: str, at_s: float, detail: str | None = None) -> None:
        entry: dict[str, Any] = {"kind": kind, "at_s": round(float(at_s), 3)}
        if detail:
            entry["detail"] = detail
        self.faults.append(entry)


def check_controls(u: np.ndarray) -> str | None:
    """What is wrong with the actor's raw continuous output u (∈ [−1, 1]^4), None if nothing."""
    u = np.asarray(u, dtype=float)
    if not np.all(np.isfinite(u)):
        return "non-finite output"
    if np.abs(u).max(initial=0.0) > 1.0 + 1e-6:
        return f"output outside [-1, 1] (max |u| {np.abs(u).max():.3g})"
    return None


def check_bounds(control: np.ndarray, low: np.ndarray, high: np.ndarray) -> str | None:
    """What is wrong with a decision's physical controls (`lacnet.controls`: finite, within
    [`low`, `high`]), None if nothing."""
    c = np.asarray(control, dtype=float)
    if not np.all(np.isfinite(c)):
        return "non-finite control"
    tol = 1e-6 * np.maximum(np.abs(high), 1.0)
    out = (c < low - tol) | (c > high + tol)
    if out.any():
        j = int(np.argmax(out))
        return f"control {j} = {c[j]:.6g} outside [{low[j]:.6g}, {high[j]:.6g}]"
    return None


__all__ = [
    "BAD_OUTPUT_LIMIT",
    "FLY",
    "HOLD",
    "LAND",
    "LINK_GIVE_UP_WALL_S",
    "LINK_TIMEOUT_S",
    "MESH_SLOTS",
    "FaultMonitor",
    "check_bounds",
    "check_controls",
]
