"""Rotary-wing propulsion power (paper Eq. 13; Zeng, Xu, Zhang, IEEE TWC 18(4), 2019, Eq. 12)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from skyfleet.config import FlightConfig


def propulsion_power_w(speed_mps: ArrayLike, cfg: FlightConfig) -> NDArray[np.float64]:
    """Propulsion power P(v) of a rotary-wing aircraft in level flight at horizontal speed v, W.

    P(v) = P0·(1 + 3v²/U_tip²) + P_i·(√(1 + v⁴/(4v0⁴)) − v²/(2v0²))^½ + ½·d0·ρ·s·A·v³
    (blade profile + induced + parasite power). With the Zeng et al. constants: hover
    P(0) = P0 + P_i ≈ 168.5 W, minimum ≈ 126 W near 10.2 m/s. Broadcasts over ``speed_mps``.
    """
    v = np.abs(np.asarray(speed_mps, float))
    v2 = v * v
    v0_2 = cfg.v0_mps * cfg.v0_mps
    blade = cfg.p0_w * (1.0 + 3.0 * v2 / (cfg.u_tip_mps * cfg.u_tip_mps))
    # √(1 + x²) − x with x = v²/(2v0²), written as 1/(√(1 + x²) + x) to avoid cancellation.
    x = v2 / (2.0 * v0_2)
    induced = cfg.pi_w * np.sqrt(1.0 / (np.sqrt(1.0 + x * x) + x))
    parasite = 0.5 * cfg.d0 * cfg.rho_kgpm3 * cfg.rotor_solidity * cfg.rotor_area_m2 * v2 * v
    return blade + induced + parasite


def propulsion_energy_j(
    speed_mps: ArrayLike, cfg: FlightConfig, dt_s: float
) -> NDArray[np.float64]:
    """Eq. 14: propulsion energy over one slot at constant speed, P(v)·Δt, J."""
    return propulsion_power_w(speed_mps, cfg) * dt_s


__all__ = ["propulsion_energy_j", "propulsion_power_w"]
