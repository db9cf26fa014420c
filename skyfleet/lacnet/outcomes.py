"""What each requester learns about its own tasks, and when: the experience a scheme may learn
from.

A requester knows of each task it homed what it sent (size, cycles, deadline), where it sent it
(the target it picked) and, once the task is done, how long it took and what it cost the
requester itself. It learns that at the task's end as the metrics count it: when the result is
in hand (release + latency), or, for a failed task, when its own recomputation finishes
(detection at T^max, or at once for a detected tamper, plus the retry). The env posts every
task's outcome to an `OutcomeMailbox` in the slot it is released and delivers it in the slot it
becomes known, so a scheme never sees an outcome before its requester could.

The energy is the requester's own: transmission, the chain's per-task overhead, and the
computation its own CPU did for the task (computed locally, declined and run at home, or
recomputed after a failure) — not a provider's computation, which the requester does not see.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from skyfleet.lacnet import loops
from skyfleet.lacnet.slot import Arrivals, Decision, Offload, Served, Settled


class TaskOutcomes(NamedTuple):
    """Tasks (T,) whose requesters learned their outcome in one slot."""

    requester: np.ndarray
    """(T,) the aircraft (row) the task was homed on, which decided where it ran."""
    slot: np.ndarray
    """(T,) the slot it was released and decided in."""
    target: np.ndarray
    """(T,) the discrete target it ran at, 0..K (0: locally, a masked choice included)."""
    data_bits: np.ndarray
    cycles: np.ndarray
    deadline_s: np.ndarray
    """(T,) its T^max."""
    ok: np.ndarray
    """(T,) completed by the chosen provider within the deadline."""
    delay_s: np.ndarray
    """(T,) its delay as the metrics count it (a failure: detection + recomputation at home)."""
    energy_j: np.ndarray
    """(T,) the requester's own energy for it (see the module's docstring), J."""
    known_s: np.ndarray
    """(T,) when the requester learned it: the slot's start + `delay_s`."""

    @property
    def size(self) -> int:
        """The number of tasks (len() of a NamedTuple counts its fields)."""
        return int(self.requester.shape[0])


def no_outcomes() -> TaskOutcomes:
    """An empty set of outcomes."""
    i, f = np.zeros(0, dtype=np.int64), np.zeros(0)
    return TaskOutcomes(i, i, i, f, f, f, np.zeros(0, dtype=bool), f, f, f)


def slot_outcome_rows(
    slot: int, t0_s: float, dec: Decision, arr: Arrivals, off: Offload, sv: Served, st: Settled
) -> np.ndarray:
    """The outcomes of a slot's tasks, each as its requester will learn it, in the mailbox's
    form: (len(TaskOutcomes._fields), T) float64, one row per field (`unpacked` reads them)."""
    b = arr.tasks
    return loops.outcome_rows(
        arr.home, arr.row, dec.target, b.data_bits, b.density_cpb, b.deadline_s,
        sv.queued_idx, sv.queued_job, sv.cpu_local, off.e_tx_j, off.e_bc_j, st.e_retry_j,
        sv.e_comp_j, sv.ok, st.delay_s, slot, t0_s,
    )  # fmt: skip


_KNOWN = TaskOutcomes._fields.index("known_s")


def unpacked(rows: np.ndarray) -> TaskOutcomes:
    """The outcomes of the columns of `rows` (one float64 row per field; the integers and the
    flags are exact in float64)."""
    req, slot, target, bits, cycles, deadline, ok, delay, energy, known = rows
    i64 = np.int64
    return TaskOutcomes(
        req.astype(i64), slot.astype(i64), target.astype(i64), bits, cycles, deadline,
        ok.astype(bool), delay, energy, known,
    )  # fmt: skip


class OutcomeMailbox:
    """Holds posted outcomes until their requesters learn them (`known_s`), one float64 row per
    field, so that posting and delivering take a few numpy calls whatever the fields."""

    def __init__(self) -> None:
        self._rows = np.zeros((len(TaskOutcomes._fields), 0))

    @property
    def pending(self) -> TaskOutcomes:
        """The outcomes not yet delivered, in the order posted."""
        return unpacked(self._rows)

    def post(self, new: TaskOutcomes) -> None:
        self.post_rows(np.array(new, dtype=np.float64))

    def post_rows(self, rows: np.ndarray) -> None:
        """Post outcomes in the box's form (`slot_outcome_rows`)."""
        self._rows = np.concatenate([self._rows, rows], axis=1)

    def deliver(self, until_s: float) -> TaskOutcomes:
        """The outcomes known by `until_s` (in the order posted), removed from the box."""
        return unpacked(self.deliver_rows(until_s))

    def deliver_rows(self, until_s: float) -> np.ndarray:
        """`deliver` in the box's form (`unpacked` reads it)."""
        out, self._rows = loops.split_columns(self._rows, self._rows[_KNOWN] <= until_s)
        return out


__all__ = ["OutcomeMailbox", "TaskOutcomes", "no_outcomes", "slot_outcome_rows", "unpacked"]
