"""Propulsion power of Eq. 13 with the Zeng et al. 2019 constants."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import optimize

from skyfleet.config import FlightConfig
from skyfleet.flight.propulsion import propulsion_energy_j, propulsion_power_w


def _eq13(v: float, c: FlightConfig) -> float:
    # Transcribed literally from the paper.
    return (
        c.p0_w * (1 + 3 * v**2 / c.u_tip_mps**2)
        + c.pi_w * (math.sqrt(1 + v**4 / (4 * c.v0_mps**4)) - v**2 / (2 * c.v0_mps**2)) ** 0.5
        + 0.5 * c.d0 * c.rho_kgpm3 * c.rotor_solidity * c.rotor_area_m2 * v**3
    )


def test_hover_power() -> None:
    cfg = FlightConfig()
    assert propulsion_power_w(0.0, cfg) == pytest.approx(cfg.p0_w + cfg.pi_w, rel=1e-12)
    assert propulsion_power_w(0.0, cfg) == pytest.approx(168.49, abs=0.01)


def test_minimum_power_speed() -> None:
    cfg = FlightConfig()
    res = optimize.minimize_scalar(
        lambda v: float(propulsion_power_w(v, cfg)), bounds=(0.0, 30.0), method="bounded"
    )
    assert res.x == pytest.approx(10.2, abs=0.1)
    assert res.fun == pytest.approx(126.0, abs=0.5)


def test_matches_literal_formula_and_vectorises() -> None:
    cfg = FlightConfig()
    v = np.array([0.0, 1.0, 5.0, 10.2, 18.0, 25.0, 40.0])
    np.testing.assert_allclose(propulsion_power_w(v, cfg), [_eq13(x, cfg) for x in v], rtol=1e-9)
    assert propulsion_power_w(v.reshape(7, 1), cfg).shape == (7, 1)
    # At v_max the parasite term dominates the rise: P(25 m/s) ≈ 249 W.
    assert propulsion_power_w(25.0, cfg) == pytest.approx(248.96, abs=0.05)


def test_energy_is_power_times_slot() -> None:
    cfg = FlightConfig()
    assert propulsion_energy_j(10.0, cfg, 2.0) == pytest.approx(2 * _eq13(10.0, cfg))
