"""What the continuous action means, in one place, numpy only (the aircraft's runtime imports it).

The control of an aircraft is four numbers in physical units, `(…, 4)`:

- 0: under `flight.trajectory = "velocity"` v_x, the east velocity command, m/s in
  [−v_max, v_max]; under `"orbit"` (the shipped scenarios) the orbit speed, m/s in
  [−v_max, v_max] (its sign the direction);
- 1: v_y, the north velocity command, m/s in [−v_max, v_max]; under orbits the orbit radius
  about the aircraft's station, m in [0, orbit_radius_max_m];
- 2: P_tx, the transmit power, W in [p_tx_min_w, p_tx_max_w];
- 3: f_alloc, the CPU frequency, Hz in [f_alloc_min_fraction·f^max, f^max] (f^max per aircraft).

`lacnet.slot.control_bounds` gives these bounds per aircraft. A learner works in u ∈ [−1, 1]^4;
`decode_controls` maps u to the controls (f^max read from the observation, so the decoding is
right on any aircraft). `hold_station` is the control of every non-moving scheme: no motion
(speed 0; under orbits radius 0 too), full transmit power, full CPU.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ControlDecoding:
    """How u ∈ [−1, 1]^4 maps to physical controls."""

    v_max_mps: float
    p_tx_min_w: float
    p_tx_max_w: float
    f_alloc_min_fraction: float
    cpu_scale_hz: float
    """Observation unit of the own `cpu_max` feature, Hz."""
    cpu_index: int
    """Index of the own `cpu_max` feature in the observation."""
    trajectory: str = "velocity"
    """`flight.trajectory`: "orbit" reads u_1 as the orbit radius in [0, orbit_radius_max_m]."""
    orbit_radius_max_m: float = 0.0

    @classmethod
    def from_env(cls, env) -> ControlDecoding:
        sc = env.scenario
        return cls(
            v_max_mps=float(sc.flight.v_max_mps),
            p_tx_min_w=float(sc.comms.p_tx_min_w),
            p_tx_max_w=float(sc.comms.p_tx_max_w),
            f_alloc_min_fraction=float(sc.tasks.f_alloc_min_fraction),
            cpu_scale_hz=float(env.scales.cpu_hz),
            cpu_index=int(env.layout.own_index("cpu_max")),
            trajectory=str(sc.flight.trajectory),
            orbit_radius_max_m=float(sc.flight.orbit_radius_max_m),
        )


def decode_controls(u: np.ndarray, obs: np.ndarray, dec: ControlDecoding) -> np.ndarray:
    """u (…, 4) in [−1, 1], obs (…, obs_dim) → [v_x, v_y, P_tx, f_alloc] (…, 4), float64
    (with orbits: [speed, radius, P_tx, f_alloc])."""
    u = np.clip(np.asarray(u, np.float64), -1.0, 1.0)
    half = 0.5 * (u + 1.0)
    f_max = np.asarray(obs, np.float64)[..., dec.cpu_index] * dec.cpu_scale_hz
    frac = dec.f_alloc_min_fraction
    return np.stack(
        [
            u[..., 0] * dec.v_max_mps,
            half[..., 1] * dec.orbit_radius_max_m
            if dec.trajectory == "orbit"
            else u[..., 1] * dec.v_max_mps,
            dec.p_tx_min_w + half[..., 2] * (dec.p_tx_max_w - dec.p_tx_min_w),
            f_max * (frac + half[..., 3] * (1.0 - frac)),
        ],
        axis=-1,
    )


def hold_station(control_high: np.ndarray) -> np.ndarray:
    """The control that holds station at full power and full CPU (`control_high` (…, 4)): what
    the fixed schemes fly and the env's discrete action mode fixes."""
    c = np.array(control_high, dtype=np.float64)
    c[..., 0:2] = 0.0
    return c


__all__ = ["ControlDecoding", "decode_controls", "hold_station"]
