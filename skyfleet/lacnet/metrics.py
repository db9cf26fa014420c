"""Episode metrics (defined in docs/metrics.md).

- delay_s: mean over all real tasks of the completion delay. A task completed within T_k^max
  with a correct result counts its end-to-end latency (upload + forwarding + queue + compute +
  T_BC). A failed task counts the time its requester learns of the failure (T_k^max for a drop
  or a late result, the return time for a detected tamper) plus the time to recompute it itself
  at its full CPU frequency (the retransmission the paper describes).
- energy_task_j: mean per real task of transmission + computation (as executed) + blockchain
  energy, plus the recomputation energy of a failed task.
- energy_system_j: mean per slot of the whole fleet's energy: propulsion of every aircraft plus
  all transmission, computation (fake DoS jobs included), blockchain and recomputation energy.
- tcr: share of real tasks completed within T_k^max with a correct result.
- trust: mean reputation R_j (at decision time) of the providers chosen for offloaded tasks;
  None when nothing was offloaded.
- malicious_share: share of offloaded tasks sent to a malicious aircraft (Byzantine or selfish;
  a Sybil identity counts as its owner).
- offered_load: real tasks' cycles released / the fleet's cycles at f^max over the same time.
- cpu_utilization: cycles executed (fake DoS jobs included) / the fleet's cycles at f^max.
- c5_*: the paper's chance constraint C5, Pr(T_total ≤ T_k^max) ≥ ε_k, read per requester over
  the episode: `c5_reliability` is ε_k, `c5_min_requester_tcr` the lowest completion rate of an
  aircraft's own tasks, `c5_met_share` the share of aircraft (with tasks) whose rate is ≥ ε_k.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from skyfleet.lacnet.loops import COUNTS, SUMS


@dataclass(frozen=True)
class SoFar:
    """The task metrics of an episode so far, as its running totals (what a live view plots;
    at the episode's end they give `EpisodeMetrics.summary`'s tcr, delay_s, energy_task_j)."""

    tasks: int
    """Real tasks with a known outcome."""
    completed: int
    """Of those, completed within T_k^max with a correct result."""
    delay_sum_s: float
    energy_task_sum_j: float
    """Transmission, computation, recomputation and the chain's share, J."""

    @property
    def tcr(self) -> float:
        return self.completed / max(self.tasks, 1)

    @property
    def delay_s(self) -> float:
        return self.delay_sum_s / max(self.tasks, 1)

    @property
    def energy_task_j(self) -> float:
        return self.energy_task_sum_j / max(self.tasks, 1)


class EpisodeMetrics:
    def __init__(self, n_uav: int, slots: int, reliability: float = 0.95) -> None:
        self.n_uav = n_uav
        self.reliability = reliability
        self.tasks_by_requester = np.zeros(n_uav, dtype=np.int64)
        self.ok_by_requester = np.zeros(n_uav, dtype=np.int64)
        self.slots = 0
        self.tasks = 0
        self.ok = 0
        self.delay_sum = 0.0
        self.task_energy_sum = 0.0
        self.offloaded = 0
        self.to_malicious = 0
        self.trust_sum = 0.0
        self.system_energy_sum = 0.0
        self.propulsion_sum = 0.0
        self.held = 0
        self.fake_jobs = 0
        self.invalid_actions = 0
        self.bc_energy_sum = 0.0
        self.blocks = 0
        self.cycles_done = 0.0
        self.capacity_cycles = 0.0
        self.offered_cycles = 0.0

    def add_slot(
        self,
        *,
        ok: np.ndarray,
        delay_s: np.ndarray,
        task_energy_j: np.ndarray,
        offloaded: np.ndarray,
        to_malicious: np.ndarray,
        trust: np.ndarray,
        uav_energy_j: np.ndarray,
        propulsion_j: np.ndarray,
        held: int,
        fake_jobs: int,
        cycles_done: float = 0.0,
        capacity_cycles: float = 0.0,
        offered_cycles: float = 0.0,
        requester: np.ndarray | None = None,
    ) -> None:
        self.slots += 1
        if requester is not None:
            self.tasks_by_requester += np.bincount(requester, minlength=self.n_uav)
            self.ok_by_requester += np.bincount(requester[ok], minlength=self.n_uav)
        self.cycles_done += cycles_done
        self.capacity_cycles += capacity_cycles
        self.offered_cycles += offered_cycles
        self.tasks += int(ok.size)
        self.ok += int(np.count_nonzero(ok))
        self.delay_sum += float(delay_s.sum())
        self.task_energy_sum += float(task_energy_j.sum())
        self.offloaded += int(np.count_nonzero(offloaded))
        self.to_malicious += int(np.count_nonzero(to_malicious))
        self.trust_sum += float(trust.sum())
        self.system_energy_sum += float(uav_energy_j.sum())
        self.propulsion_sum += float(propulsion_j.sum())
        self.held += held
        self.fake_jobs += fake_jobs

    def add_chain(self, tick: Any) -> None:
        """Energy the chain's blocks cost (pbft engine): shared by the tasks, spent by the fleet."""
        e = float(np.sum(tick.e_bc_j))
        self.bc_energy_sum += e
        self.task_energy_sum += e
        self.system_energy_sum += e
        self.blocks += tick.blocks

    def so_far(self) -> SoFar:
        return SoFar(self.tasks, self.ok, self.delay_sum, self.task_energy_sum)

    def summary(self, slot_s: float) -> dict[str, Any]:
        t = max(self.tasks, 1)
        s = max(self.slots, 1)
        return {
            "delay_s": self.delay_sum / t,
            "energy_task_j": self.task_energy_sum / t,
            "energy_system_j": self.system_energy_sum / s,
            "energy_system_per_uav_j": self.system_energy_sum / s / self.n_uav,
            "tcr": self.ok / t,
            "trust": (self.trust_sum / self.offloaded) if self.offloaded else None,
            "malicious_share": (self.to_malicious / self.offloaded) if self.offloaded else 0.0,
            "slots": self.slots,
            "tasks": self.tasks,
            "completed": self.ok,
            "offloaded": self.offloaded,
            "offload_share": self.offloaded / t,
            "propulsion_j_per_slot": self.propulsion_sum / s,
            "separation_holds": self.held,
            "dos_fake_jobs": self.fake_jobs,
            "invalid_actions": self.invalid_actions,
            "energy_bc_j": self.bc_energy_sum,
            "offered_load": self.offered_cycles / max(self.capacity_cycles, 1e-30),
            "cpu_utilization": self.cycles_done / max(self.capacity_cycles, 1e-30),
            "slot_s": slot_s,
            **self._c5(),
        }

    def _c5(self) -> dict[str, Any]:
        has = self.tasks_by_requester > 0
        rate = self.ok_by_requester[has] / self.tasks_by_requester[has]
        return {
            "c5_reliability": self.reliability,
            "c5_min_requester_tcr": float(rate.min()) if rate.size else None,
            "c5_met_share": float(np.mean(rate >= self.reliability)) if rate.size else None,
        }


class BatchMetrics:
    """`EpisodeMetrics` of E episodes as (E,) accumulators (E = 1: the single env's), each
    slot's figures added per episode in one pass (`loops.count`)."""

    INT = ("slots", "tasks", "ok", "offloaded", "to_malicious", "held", "fake_jobs", "blocks")
    FLOAT = (
        "delay_sum",
        "task_energy_sum",
        "trust_sum",
        "system_energy_sum",
        "propulsion_sum",
        "cycles_done",
        "capacity_cycles",
        "offered_cycles",
        "bc_energy_sum",
    )

    def __init__(self, e: int, n: int, slots: int, reliability: float) -> None:
        self.e, self.n, self.slots_planned, self.reliability = e, n, slots, reliability
        self._counts = np.zeros((e, len(COUNTS)), dtype=np.int64)
        self._sums = np.zeros((e, len(SUMS)))
        # `loops.count` adds each slot's figures to these two (`task_totals`); `acc` names
        # their columns (views) and holds the other accumulators
        self.acc: dict[str, np.ndarray] = {k: np.zeros(e, dtype=np.int64) for k in self.INT}
        self.acc.update({k: np.zeros(e) for k in self.FLOAT})
        self.acc.update({k: self._counts[:, i] for i, k in enumerate(COUNTS)})
        self.acc.update({k: self._sums[:, i] for i, k in enumerate(SUMS)})
        self.invalid_actions = np.zeros(e, dtype=np.int64)
        self.tasks_by_requester = np.zeros((e, n), dtype=np.int64)
        self.ok_by_requester = np.zeros((e, n), dtype=np.int64)
        self.task_totals = (
            self._counts, self._sums, self.tasks_by_requester.reshape(-1),
            self.ok_by_requester.reshape(-1),
        )  # fmt: skip
        """What `loops.count` adds each slot's task figures to, in its arguments' order: the
        `loops.COUNTS` (E, 6) and `loops.SUMS` (E, 5), each requester row's tasks and completed
        tasks (E·N,) (views of the accumulators)."""

    def add(
        self, uav_energy_j: np.ndarray, propulsion_j: np.ndarray, capacity_cycles: np.ndarray
    ) -> None:
        """One slot, besides its tasks (which `loops.count` adds to `task_totals`): per
        episode its capacity (E,); per aircraft (E, N) its energy and propulsion energy."""
        a = self.acc
        a["slots"] += 1
        a["capacity_cycles"] += capacity_cycles
        # `sum(axis=1)`'s reduction (the same pairwise sums) without its Python wrapper
        a["system_energy_sum"] += np.add.reduce(uav_energy_j, axis=1)
        a["propulsion_sum"] += np.add.reduce(propulsion_j, axis=1)

    def add_chain(self, tick: Any) -> None:
        """Energy the chain's blocks cost (pbft engine): shared by the tasks, spent by the
        fleet; `tick.e_bc_j` per aircraft (E·N,)."""
        e_bc = np.reshape(tick.e_bc_j, (self.e, -1)).sum(axis=1)
        for k in ("bc_energy_sum", "task_energy_sum", "system_energy_sum"):
            self.acc[k] += e_bc
        self.acc["blocks"] += tick.blocks

    def so_far(self, i: int) -> SoFar:
        """Episode i's task metrics so far."""
        a = self.acc
        return SoFar(
            int(a["tasks"][i]), int(a["ok"][i]), float(a["delay_sum"][i]),
            float(a["task_energy_sum"][i]),
        )  # fmt: skip

    def episode(self, i: int) -> EpisodeMetrics:
        """Episode i's `EpisodeMetrics` (a copy)."""
        m = EpisodeMetrics(self.n, self.slots_planned, self.reliability)
        for k in self.INT:
            setattr(m, k, int(self.acc[k][i]))
        for k in self.FLOAT:
            setattr(m, k, float(self.acc[k][i]))
        m.invalid_actions = int(self.invalid_actions[i])
        m.tasks_by_requester = self.tasks_by_requester[i].copy()
        m.ok_by_requester = self.ok_by_requester[i].copy()
        return m
