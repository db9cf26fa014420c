"""Rotary-wing propulsion power (paper Eq. 13; Zeng, Xu, Zhang, IEEE TWC 18(4), 2019, Eq. 12)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from skyfleet.config import FlightConfig
from skyfleet.jit import compiled


def _power_rows(
    speed_mps: NDArray[np.float64],
    p0_w: float,
    u_tip2: float,
    pi_w: float,
    two_v0_2: float,
    parasite: float,
    out: NDArray[np.float64],
) -> None:
    """`propulsion_power_w` of each speed into `out` (flat), the constants folded as there."""
    for i in range(speed_mps.shape[0]):
        v = abs(speed_mps[i])
        v2 = v * v
        x = v2 / two_v0_2
        out[i] = (
            p0_w * (1.0 + 3.0 * v2 / u_tip2)
            + pi_w * math.sqrt(1.0 / (math.sqrt(1.0 + x * x) + x))
            + parasite * v2 * v
        )


power_rows = compiled(_power_rows)
"""`_power_rows` compiled (numba), or the Python loop itself where `SKYFLEET_JIT=0`."""


def propulsion_power_w(speed_mps: ArrayLike, cfg: FlightConfig) -> NDArray[np.float64]:
    """Propulsion power P(v) of a rotary-wing aircraft in level flight at horizontal speed v, W.

    P(v) = P0·(1 + 3v²/U_tip²) + P_i·(√(1 + v⁴/(4v0⁴)) − v²/(2v0²))^½ + ½·d0·ρ·s·A·v³
    (blade profile + induced + parasite power). With the Zeng et al. constants: hover
    P(0) = P0 + P_i ≈ 168.5 W, minimum ≈ 126 W near 10.2 m/s. Broadcasts over ``speed_mps``.
    √(1 + x²) − x with x = v²/(2v0²) is written as 1/(√(1 + x²) + x) to avoid cancellation.
    """
    v = np.asarray(speed_mps, float)
    out = np.empty(v.shape)
    power_rows(
        np.ascontiguousarray(v).reshape(-1), cfg.p0_w, cfg.u_tip_mps * cfg.u_tip_mps, cfg.pi_w,
        2.0 * (cfg.v0_mps * cfg.v0_mps),
        0.5 * cfg.d0 * cfg.rho_kgpm3 * cfg.rotor_solidity * cfg.rotor_area_m2,
        out.reshape(-1),
    )  # fmt: skip
    return out[()]


def propulsion_energy_j(
    speed_mps: ArrayLike, cfg: FlightConfig, dt_s: float
) -> NDArray[np.float64]:
    """Eq. 14: propulsion energy over one slot at constant speed, P(v)·Δt, J."""
    return propulsion_power_w(speed_mps, cfg) * dt_s


__all__ = ["propulsion_energy_j", "propulsion_power_w"]
