"""Ground task generators: Poisson arrivals of tasks (D_k, C_k, T_k^max) per device and slot."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from skyfleet.config import TaskConfig


@dataclass(frozen=True)
class TaskBatch:
    """Tasks released in one slot, one entry per task (all arrays shape (K,))."""

    device: np.ndarray
    """Index of the ground device that generated the task."""
    data_bits: np.ndarray
    """Data size D_k, bits."""
    density_cpb: np.ndarray
    """Computation density C_k, cycles/bit."""
    deadline_s: np.ndarray
    """Maximum tolerable latency T_k^max, seconds (relative to release)."""

    @property
    def cycles(self) -> np.ndarray:
        """Work D_k·C_k, CPU cycles."""
        return self.data_bits * self.density_cpb

    def __len__(self) -> int:
        return int(self.device.size)


def draw_tasks(
    cfg: TaskConfig, n: int, rng: np.random.Generator, device: np.ndarray | None = None
) -> TaskBatch:
    """`n` task tuples with D, C, T^max uniform in their configured ranges."""
    return TaskBatch(
        device=np.zeros(n, dtype=np.int64) if device is None else device,
        data_bits=rng.uniform(cfg.data_min_bits, cfg.data_max_bits, n),
        density_cpb=rng.uniform(cfg.density_min_cycles_per_bit, cfg.density_max_cycles_per_bit, n),
        deadline_s=rng.uniform(cfg.deadline_min_s, cfg.deadline_max_s, n),
    )


def device_rates(cfg: TaskConfig, rng: np.random.Generator) -> np.ndarray:
    """Per-device arrival rates λ_m ∝ 1 + spread·u, u ~ U[−1, 1], scaled so that their mean is
    exactly λ (the scenario's offered load does not depend on the draw)."""
    w = 1.0 + cfg.arrival_spread * rng.uniform(-1.0, 1.0, cfg.n_devices)
    return cfg.arrival_rate * w * (cfg.n_devices / w.sum())


class TaskGenerators:
    """M ground devices, device m emitting Poisson(λ_m) tasks per slot."""

    def __init__(self, cfg: TaskConfig, rates: np.ndarray, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rates = rates
        self.rng = rng

    def emit(self) -> TaskBatch:
        counts = self.rng.poisson(self.rates)
        device = np.repeat(np.arange(self.cfg.n_devices), counts)
        return draw_tasks(self.cfg, int(device.size), self.rng, device)

    @property
    def mean_cycles_per_task(self) -> float:
        c = self.cfg
        return (
            0.5
            * (c.data_min_bits + c.data_max_bits)
            * 0.5
            * (c.density_min_cycles_per_bit + c.density_max_cycles_per_bit)
        )

    def offered_load_hz(self, slot_s: float) -> float:
        """Mean offered work, cycles per second of sim time."""
        return float(self.rates.sum()) * self.mean_cycles_per_task / slot_s
