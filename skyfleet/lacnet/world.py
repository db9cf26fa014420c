"""The draws that fix one episode's world: hardware, ground devices, start positions, adversary
roles and the random streams of tasks, channels and behaviours.

`World.draw(scenario, seed)` is the one place these are derived from a seed, so the fast path's
env and the SIL swarm built for the same scenario and seed have the same aircraft (f^max), the
same ground devices (positions, rates), the same start positions, the same adversaries and the
same task stream.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from skyfleet.config import Scenario
from skyfleet.lacnet.adversaries import Adversaries
from skyfleet.lacnet.layout import device_positions, initial_uav_positions
from skyfleet.lacnet.tasks import device_rates


@dataclass(frozen=True)
class Hardware:
    """What does not change over an env's life (it bounds the action spaces)."""

    cpu_max_hz: np.ndarray
    """(N,) f_n^max."""
    dev_pos_enu_m: np.ndarray
    """(M, 3) ground device positions."""
    dev_rate: np.ndarray
    """(M,) task arrival rates λ_m per slot."""

    @classmethod
    def draw(cls, sc: Scenario, base_seed: int) -> Hardware:
        rng = np.random.default_rng(np.random.SeedSequence([base_seed, 0xC0DE]))
        cpu = rng.uniform(sc.tasks.cpu_min_hz, sc.tasks.cpu_max_hz, sc.n_uav)
        return cls(cpu, device_positions(sc, base_seed), device_rates(sc.tasks, rng))


@dataclass(frozen=True)
class Streams:
    """One episode's independent random streams (spawned from the episode seed)."""

    adversary: np.random.Generator
    tasks: np.random.Generator
    channel: np.random.Generator
    behaviour: np.random.Generator
    dos: np.random.Generator

    @classmethod
    def spawn(cls, seed: int) -> Streams:
        ss = np.random.SeedSequence([int(seed), 0x51A7])
        return cls(*(np.random.default_rng(s) for s in ss.spawn(5)))


@dataclass(frozen=True)
class World:
    """Hardware plus one episode's start positions, adversaries and streams."""

    hardware: Hardware
    pos_enu_m: np.ndarray
    """(N, 3) start positions."""
    adversaries: Adversaries
    streams: Streams

    @classmethod
    def episode(cls, sc: Scenario, seed: int, hardware: Hardware) -> World:
        """Episode `seed` on the given hardware (what an env's reset draws)."""
        st = Streams.spawn(seed)
        adv = Adversaries(sc.adversary, sc.n_uav, sc.n_byzantine, sc.n_selfish, st.adversary)
        return cls(hardware, initial_uav_positions(sc, seed), adv, st)

    @classmethod
    def draw(cls, sc: Scenario, seed: int, base_seed: int | None = None) -> World:
        """The world of episode `seed` (hardware from `base_seed`, default the same seed — as
        `skyfleet run --seed S` builds its env with seed S and runs episode S)."""
        return cls.episode(sc, seed, Hardware.draw(sc, seed if base_seed is None else base_seed))


__all__ = ["Hardware", "Streams", "World"]
