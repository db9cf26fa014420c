"""Initial placement of aircraft and ground task generators.

Both come from one seed, so the SIL launcher (`skyfleet sitl`) and the fast-path simulator start
the same fleet at the same positions for the same scenario and seed.
"""

from __future__ import annotations

import numpy as np

from skyfleet.config import FlightConfig, Scenario

_PLACEMENT_TRIES = 200


def _separated_points(cfg: FlightConfig, n: int, rng: np.random.Generator) -> np.ndarray:
    """n points uniform in the area with pairwise horizontal distance ≥ d_min (dart throwing)."""
    pts = np.empty((n, 2))
    placed = 0
    d2 = cfg.d_min_m**2
    for _ in range(_PLACEMENT_TRIES):
        cand = rng.uniform((0.0, 0.0), (cfg.area_x_m, cfg.area_y_m), size=(4 * n, 2))
        for c in cand:
            if placed == n:
                return pts
            if placed == 0 or np.min(np.sum((pts[:placed] - c) ** 2, axis=1)) >= d2:
                pts[placed] = c
                placed += 1
        if placed == n:
            return pts
    raise ValueError(
        f"cannot place {n} aircraft {cfg.d_min_m} m apart in a "
        f"{cfg.area_x_m} x {cfg.area_y_m} m area after {_PLACEMENT_TRIES} rounds"
    )


def layout_rngs(seed: int) -> tuple[np.random.Generator, np.random.Generator]:
    """Generators for (aircraft placement, device placement), spawned from one SeedSequence."""
    a, b = np.random.SeedSequence([int(seed), 0x5CA1E]).spawn(2)
    return np.random.default_rng(a), np.random.default_rng(b)


def initial_uav_positions(scenario: Scenario, seed: int | None = None) -> np.ndarray:
    """Aircraft start positions, ENU metres (x east, y north from the area's corner, z = H_n).

    Horizontal positions are uniform with pairwise separation ≥ d_min (constraint C2); the
    quasi-static altitude H_n is uniform in [altitude_min_m, altitude_max_m].
    """
    rng, _ = layout_rngs(scenario.seed if seed is None else seed)
    f = scenario.flight
    xy = _separated_points(f, scenario.n_uav, rng)
    z = rng.uniform(f.altitude_min_m, f.altitude_max_m, size=scenario.n_uav)
    return np.column_stack([xy, z])


def device_positions(scenario: Scenario, seed: int | None = None) -> np.ndarray:
    """Ground task generators, ENU metres with z = 0 (fixed per seed): a `hotspot_fraction` of
    them Gaussian around `hotspots` urban centres, the rest uniform over the area."""
    _, rng = layout_rngs(scenario.seed if seed is None else seed)
    f, t = scenario.flight, scenario.tasks
    hi = np.array([f.area_x_m, f.area_y_m])
    xy = rng.uniform((0.0, 0.0), hi, size=(t.n_devices, 2))
    n_hot = int(round(t.hotspot_fraction * t.n_devices)) if t.hotspots > 0 else 0
    if n_hot:
        centres = rng.uniform(0.1 * hi, 0.9 * hi, size=(t.hotspots, 2))
        which = rng.integers(0, t.hotspots, n_hot)
        xy[:n_hot] = np.clip(centres[which] + rng.normal(0.0, t.hotspot_std_m, (n_hot, 2)), 0.0, hi)
    return np.column_stack([xy, np.zeros(t.n_devices)])
