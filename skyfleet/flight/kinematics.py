"""Vectorised kinematic fleet of the fast path: Ruckig-smoothed velocity, v_max (C1), d_min (C2).

One `step` per slot Δt, for all N aircraft at once:

1. the commanded horizontal velocity of each aircraft is clamped to ‖v‖ ≤ v_max;
2. one Ruckig call moves the 2N axes (x, y of every aircraft) towards it under per-axis
   acceleration and jerk limits;
3. the resulting velocity is clamped to ‖v‖ ≤ v_max again, and the displacement to
   ‖Δq‖ ≤ v_max·Δt (C1), since independent axes can briefly exceed the norm;
4. the area boundary stops the outward velocity component and zeroes that axis's acceleration;
5. `enforce_separation` restores d_min (C2), holding aircraft at their previous positions
   (velocity and acceleration zeroed) as the last resort; `held` says which.

Altitudes are quasi-static: set at `reset`, never changed by `step`.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from skyfleet.config import FlightConfig
from skyfleet.flight.propulsion import propulsion_power_w
from skyfleet.flight.separation import enforce_separation, min_separation_m
from skyfleet.flight.smoothing import RuckigSmoother

FloatArray = NDArray[np.float64]


def stop_at_area(
    xy: FloatArray, vel: FloatArray, acc: FloatArray, hi_xy: FloatArray
) -> NDArray[np.bool_]:
    """Clip positions (…, 2) to [0, hi_xy] in place, stop the outward velocity and reset the
    acceleration of every axis that left the area; returns the axes that did (…, 2)."""
    low = xy < 0.0
    high = xy > hi_xy
    hit = low | high
    if hit.any():
        np.clip(xy, 0.0, hi_xy, out=xy)
        vel[low & (vel < 0.0)] = 0.0
        vel[high & (vel > 0.0)] = 0.0
        acc[hit] = 0.0
    return hit


def halt(held: NDArray[np.bool_], vel: FloatArray, acc: FloatArray, speed: FloatArray) -> None:
    """Aircraft the separation rule held (any leading shape) stop: velocity, acceleration and
    speed zeroed in place."""
    if held.any():
        vel[held] = 0.0
        acc[held] = 0.0
        speed[held] = 0.0


class KinematicFleet:
    """N point-mass aircraft in the ENU frame (x east, y north, z up), metres and seconds."""

    def __init__(self, cfg: FlightConfig, n: int, dt_s: float) -> None:
        if n < 1:
            raise ValueError(f"n = {n}: expected at least one aircraft")
        if not (dt_s > 0 and math.isfinite(dt_s)):
            raise ValueError(f"dt_s = {dt_s}: expected a positive slot length in seconds")
        self.cfg = cfg
        self.n = n
        self.dt_s = dt_s
        self.budget_m = cfg.v_max_mps * dt_s
        """C1 budget v_max·Δt: the farthest an aircraft may move in one slot, metres."""
        self._area = (cfg.area_x_m, cfg.area_y_m)
        self._hi_xy = np.array([cfg.area_x_m, cfg.area_y_m])
        self._smoother = RuckigSmoother(2 * n, dt_s, cfg.a_max_mps2, cfg.j_max_mps3)
        self.pos_enu_m = np.zeros((n, 3))
        """Positions (x, y, z), metres."""
        self.vel_enu_mps = np.zeros((n, 2))
        """Horizontal velocities (v_x, v_y), m/s."""
        self.acc_enu_mps2 = np.zeros((n, 2))
        """Horizontal accelerations (a_x, a_y), m/s²."""
        self.speed_mps = np.zeros(n)
        """Horizontal speeds ‖v‖, m/s."""
        self.held = np.zeros(n, dtype=bool)
        """Aircraft the separation guard kept at their previous position in the last step."""
        self.pushed = np.zeros(n, dtype=bool)
        """Aircraft the separation guard pushed apart (and did not hold) in the last step."""
        self._ready = False

    def reset(self, pos_enu_m: ArrayLike) -> None:
        """Place the fleet at rest at ``pos_enu_m`` (N, 3); z is the quasi-static altitude.

        Raises ValueError if a position is outside the area or the altitude band, or two aircraft
        are closer than d_min.
        """
        cfg = self.cfg
        pos = np.array(pos_enu_m, dtype=float)
        if pos.shape != (self.n, 3):
            raise ValueError(f"pos_enu_m has shape {pos.shape}: expected ({self.n}, 3)")
        if not np.all(np.isfinite(pos)):
            raise ValueError("pos_enu_m contains a non-finite value")
        tol = 1e-9
        inside = (
            (pos[:, 0] >= -tol)
            & (pos[:, 0] <= cfg.area_x_m + tol)
            & (pos[:, 1] >= -tol)
            & (pos[:, 1] <= cfg.area_y_m + tol)
        )
        if not inside.all():
            i = int(np.argmin(inside))
            raise ValueError(
                f"aircraft {i} at ({pos[i, 0]:.6g}, {pos[i, 1]:.6g}) m is outside the area "
                f"[0, {cfg.area_x_m}] × [0, {cfg.area_y_m}] m"
            )
        band = (pos[:, 2] >= cfg.altitude_min_m - tol) & (pos[:, 2] <= cfg.altitude_max_m + tol)
        if not band.all():
            i = int(np.argmin(band))
            raise ValueError(
                f"aircraft {i} altitude {pos[i, 2]:.6g} m is outside "
                f"[{cfg.altitude_min_m}, {cfg.altitude_max_m}] m"
            )
        sep = min_separation_m(pos)
        if sep < cfg.d_min_m:
            raise ValueError(
                f"closest pair is {sep:.6g} m apart: expected ≥ d_min = {cfg.d_min_m} m"
            )
        np.clip(pos[:, 0], 0.0, cfg.area_x_m, out=pos[:, 0])
        np.clip(pos[:, 1], 0.0, cfg.area_y_m, out=pos[:, 1])
        np.clip(pos[:, 2], cfg.altitude_min_m, cfg.altitude_max_m, out=pos[:, 2])
        self.pos_enu_m = pos
        self.vel_enu_mps = np.zeros((self.n, 2))
        self.acc_enu_mps2 = np.zeros((self.n, 2))
        self.speed_mps = np.zeros(self.n)
        self.held = np.zeros(self.n, dtype=bool)
        self.pushed = np.zeros(self.n, dtype=bool)
        self._ready = True

    def step(self, cmd_vel_enu_mps: ArrayLike) -> None:
        """Advance one slot towards the commanded horizontal velocities (N, 2), m/s."""
        if not self._ready:
            raise RuntimeError("KinematicFleet.step called before reset")
        cfg = self.cfg
        n = self.n
        v_max = cfg.v_max_mps
        cmd = np.asarray(cmd_vel_enu_mps, dtype=float)
        if cmd.shape != (n, 2):
            raise ValueError(f"cmd_vel_enu_mps has shape {cmd.shape}: expected ({n}, 2)")
        norm = np.hypot(cmd[:, 0], cmd[:, 1])
        norm_max = float(norm.max())
        if not math.isfinite(norm_max):
            raise ValueError("cmd_vel_enu_mps contains a non-finite value")
        # 1. Clamp each commanded vector to v_max (Ruckig ignores max_velocity here).
        if norm_max > v_max:
            cmd = cmd * np.minimum(1.0, v_max / np.maximum(norm, 1e-300))[:, None]

        prev = self.pos_enu_m
        prev_xy = prev[:, :2]
        # 2. One Ruckig call for all 2N axes, flattened [x0, y0, x1, y1, ...].
        p, v, a = self._smoother.step(
            prev_xy.ravel(), self.vel_enu_mps.ravel(), self.acc_enu_mps2.ravel(), cmd.ravel()
        )
        xy = p.reshape(n, 2)
        vel = v.reshape(n, 2)
        acc = a.reshape(n, 2)

        # 3. Speed and C1 clamps (independent axes can briefly exceed the norm).
        speed = np.hypot(vel[:, 0], vel[:, 1])
        if speed.max() > v_max:
            s = np.minimum(1.0, v_max / np.maximum(speed, 1e-300))
            vel *= s[:, None]
            acc *= s[:, None]
            speed *= s
        disp = xy - prev_xy
        step_m = np.hypot(disp[:, 0], disp[:, 1])
        if step_m.max() > self.budget_m:
            s = np.minimum(1.0, self.budget_m / np.maximum(step_m, 1e-300))
            xy = prev_xy + disp * s[:, None]

        # 4. Area boundary: clip, stop outward motion, reset that axis's acceleration.
        if stop_at_area(xy, vel, acc, self._hi_xy).any():
            speed = np.hypot(vel[:, 0], vel[:, 1])

        # 5. Separation (C2).
        cand = prev.copy()
        cand[:, :2] = xy
        pos, held, pushed = enforce_separation(prev, cand, cfg.d_min_m, self.budget_m, self._area)
        halt(held, vel, acc, speed)
        self.pos_enu_m = pos
        self.vel_enu_mps = vel
        self.acc_enu_mps2 = acc
        self.speed_mps = speed
        self.held = held
        self.pushed = pushed

    def propulsion_power_w(self) -> FloatArray:
        """Eq. 13 at each aircraft's current horizontal speed, (N,), W."""
        return propulsion_power_w(self.speed_mps, self.cfg)


__all__ = ["KinematicFleet"]
