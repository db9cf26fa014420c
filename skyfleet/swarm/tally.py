"""What the swarm measured, as the fast path reports it: per-slot arrays into `EpisodeMetrics`.

Tasks finish in later slots than they are released in, so outcomes are kept by release slot
and handed to `EpisodeMetrics.add_slot` at the end (the driver drains the last slots' tasks
to their outcomes first). The result has the keys of `skyfleet run
--json`, plus the swarm's own.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from skyfleet.flight.propulsion import propulsion_power_w
from skyfleet.lacnet.metrics import EpisodeMetrics, SoFar
from skyfleet.swarm.offload import Outcome


class Tally:
    def __init__(self, sc, malicious: np.ndarray, cpu_max_hz: np.ndarray) -> None:
        self.sc = sc
        self.n = sc.n_uav
        self.malicious = malicious
        self.capacity_cycles = float(np.sum(cpu_max_hz) * sc.sim.slot_s)
        self.outcomes: dict[int, list[Outcome]] = defaultdict(list)
        self.reputation: dict[int, np.ndarray] = {}
        """Per slot: the reputations the agents saw when they decided."""
        self.spent_j = np.zeros(self.n)
        self.cycles_done = 0.0
        self.prop_j: dict[int, np.ndarray] = {}
        self.chain_ticks: list = []
        self.provider_j: dict[tuple[int, int], float] = {}
        """Computation energy a provider spent on each offloaded task, J."""
        self._so_far = [0, 0, 0.0, 0.0]
        """Running totals of `so_far` (tasks, completed, delay, task energy)."""

    def slot_of(self, t_s: float) -> int:
        return int(t_s // self.sc.sim.slot_s + 1e-9)

    def outcome(self, o: Outcome) -> None:
        self.outcomes[self.slot_of(o.task.slot_start_s)].append(o)
        run = self._so_far
        run[0] += 1
        run[1] += int(o.ok)
        run[2] += o.delay_s
        run[3] += o.energy_j

    def chain(self, tick) -> None:
        """A slot's chain tick (blocks placed or consensus messages sent)."""
        self.chain_ticks.append(tick)
        self._so_far[3] += float(np.sum(tick.e_bc_j))

    def so_far(self) -> SoFar:
        """The task metrics of the outcomes known so far, as `EpisodeMetrics.so_far` counts
        them (the same totals once the last tasks are drained)."""
        return SoFar(*self._so_far)

    def spent(
        self, node: int, energy_j: float, cycles: float, task: tuple[int, int] | None = None
    ) -> None:
        """Computation on the fleet's CPUs: energy for another's task (J; `task` = (requester,
        task id)) and cycles run."""
        self.spent_j[node] += energy_j
        self.cycles_done += cycles
        if task is not None:
            self.provider_j[task] = self.provider_j.get(task, 0.0) + energy_j
            self._so_far[3] += energy_j

    def flight(self, k: int, speed_mps: np.ndarray, dt_s: float) -> None:
        """Propulsion over one slot from the telemetry speeds (Eqs. 13–14)."""
        self.prop_j[k] = propulsion_power_w(speed_mps, self.sc.flight) * dt_s

    def metrics(self, slots: int) -> EpisodeMetrics:
        m = EpisodeMetrics(self.n, slots, self.sc.tasks.reliability)
        spent_per_slot = self.spent_j / max(slots, 1)
        for k in range(slots):
            outs = self.outcomes.get(k, [])
            ok = np.array([o.ok for o in outs], dtype=bool)
            req = np.array([o.task.requester for o in outs], dtype=np.int64)
            target = np.array([o.target for o in outs], dtype=np.int64)
            off = target != req
            e_task = np.array([o.energy_j for o in outs], dtype=np.float64)
            e_prov = np.array(
                [self.provider_j.get((o.task.requester, o.task.task), 0.0) for o in outs]
            )
            prop = self.prop_j.get(k, np.zeros(self.n))
            uav_e = prop + np.bincount(req, e_task, self.n) + spent_per_slot
            m.add_slot(
                ok=ok,
                delay_s=np.array([o.delay_s for o in outs], dtype=np.float64),
                task_energy_j=e_task + e_prov,  # wherever it was computed, as the fast path
                offloaded=off,
                to_malicious=off & self.malicious[np.maximum(target, 0)],
                trust=self.reputation.get(k, np.zeros(self.n))[target[off]],
                uav_energy_j=uav_e,
                propulsion_j=prop,
                held=0,
                fake_jobs=0,
                offered_cycles=float(sum(o.task.cycles for o in outs)),
                cycles_done=self.cycles_done / max(slots, 1),
                capacity_cycles=self.capacity_cycles,
                requester=req,
            )
        for tick in self.chain_ticks:
            m.add_chain(tick)
        return m


__all__ = ["Tally"]
