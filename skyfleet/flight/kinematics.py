"""Vectorised kinematic fleet of the fast path: Ruckig-smoothed velocity, v_max (C1), d_min (C2).

One `step` per slot Δt, for all N aircraft at once:

1. the commanded horizontal velocity of each aircraft is clamped to ‖v‖ ≤ v_max;
2. one Ruckig call moves the 2N axes (x, y of every aircraft) towards it under per-axis
   acceleration and jerk limits;
3. the resulting velocity is clamped to ‖v‖ ≤ v_max again, and the displacement to
   ‖Δq‖ ≤ v_max·Δt (C1), since independent axes can briefly exceed the norm;
4. the area boundary stops the outward velocity component and zeroes that axis's acceleration;
5. `enforce_separation` restores d_min (C2), holding aircraft at their previous positions
   (velocity and acceleration zeroed) as the last resort; `held` says which. It runs only on
   the fleets where some pair can come that close in the step (a bound on the pairs' relative
   step says which; where none can, it would change nothing).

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
from skyfleet.jit import compiled

FloatArray = NDArray[np.float64]


def halt(held: NDArray[np.bool_], vel: FloatArray, acc: FloatArray, speed: FloatArray) -> None:
    """Aircraft the separation rule held (any leading shape) stop: velocity, acceleration and
    speed zeroed in place."""
    if held.any():
        vel[held] = 0.0
        acc[held] = 0.0
        speed[held] = 0.0


def _clamp_command(
    cmd: FloatArray, vel: FloatArray, acc: FloatArray, v_max_mps: float, out: FloatArray
) -> int:
    """Step 1 over the (R, 2) rows: each commanded vector clamped to v_max into `out` (a factor
    of exactly 1 where ‖v‖ ≤ v_max). Returns −1 for a non-finite command, 0 where every axis
    is at rest (velocity, acceleration and command all 0: Ruckig would leave it), else 1."""
    moving = 0
    for i in range(cmd.shape[0]):
        norm = np.hypot(cmd[i, 0], cmd[i, 1])
        if not math.isfinite(norm):
            return -1
        s = v_max_mps / (norm if norm > 1e-300 else 1e-300)
        s = 1.0 if 1.0 < s else s
        for k in range(2):
            out[i, k] = cmd[i, k] * s
            if out[i, k] != 0.0 or vel[i, k] != 0.0 or acc[i, k] != 0.0:
                moving = 1
    return moving


def _after_smoothing(
    prev: FloatArray,
    xy: FloatArray,
    vel: FloatArray,
    acc: FloatArray,
    speed: FloatArray,
    cand: FloatArray,
    pair_sq_m2: FloatArray,
    near: NDArray[np.bool_],
    v_max_mps: float,
    budget_m: float,
    hi_x_m: float,
    hi_y_m: float,
    d_min_m: float,
) -> None:
    """Steps 3-4 and the near test of each of the E fleets, in place: `xy`, `vel`, `acc`
    (E, N, 2) from the smoother become the clamped state, `speed` (E, N) its speeds, `cand`
    (E, N, 3) the candidate positions (the altitudes of `prev`), and `near` (E,) says whether
    some pair can come within d_min on the way from `prev` to `cand` (`pair_sq_m2` (E, P):
    the pairs' squared distances at `prev`, pairs i < j in row order). A pair's relative step
    is at most twice the fleet's longest step, so a fleet whose closest pair is farther apart
    than that bound (inflated by 1e-9, far beyond any rounding) plus d_min has no near pair;
    the exact pair test runs on the others only."""
    e_n, n = xy.shape[0], xy.shape[1]
    hi = (hi_x_m, hi_y_m)
    for e in range(e_n):
        # 3. Speed and C1 clamps (independent axes can briefly exceed the norm).
        over = False
        for i in range(n):
            sp = np.hypot(vel[e, i, 0], vel[e, i, 1])
            s = v_max_mps / (sp if sp > 1e-300 else 1e-300)
            s = 1.0 if 1.0 < s else s
            for k in range(2):
                vel[e, i, k] *= s
                acc[e, i, k] *= s
            speed[e, i] = sp * s
            step_m = np.hypot(xy[e, i, 0] - prev[e, i, 0], xy[e, i, 1] - prev[e, i, 1])
            over = over or step_m > budget_m
        if over:
            for i in range(n):
                dx, dy = xy[e, i, 0] - prev[e, i, 0], xy[e, i, 1] - prev[e, i, 1]
                step_m = np.hypot(dx, dy)
                s = budget_m / (step_m if step_m > 1e-300 else 1e-300)
                s = 1.0 if 1.0 < s else s
                xy[e, i, 0] = prev[e, i, 0] + dx * s
                xy[e, i, 1] = prev[e, i, 1] + dy * s
        # 4. Area boundary: clip, stop outward motion, reset that axis's acceleration.
        edge = False
        for i in range(n):
            for k in range(2):
                if xy[e, i, k] < 0.0:
                    xy[e, i, k] = 0.0
                    if vel[e, i, k] < 0.0:
                        vel[e, i, k] = 0.0
                    acc[e, i, k] = 0.0
                    edge = True
                elif xy[e, i, k] > hi[k]:
                    xy[e, i, k] = hi[k]
                    if vel[e, i, k] > 0.0:
                        vel[e, i, k] = 0.0
                    acc[e, i, k] = 0.0
                    edge = True
        longest2 = 0.0
        for i in range(n):
            if edge:
                speed[e, i] = np.hypot(vel[e, i, 0], vel[e, i, 1])
            cand[e, i, 0], cand[e, i, 1], cand[e, i, 2] = xy[e, i, 0], xy[e, i, 1], prev[e, i, 2]
            sx, sy = xy[e, i, 0] - prev[e, i, 0], xy[e, i, 1] - prev[e, i, 1]
            sq = sx * sx + sy * sy
            longest2 = sq if sq > longest2 else longest2
        # 5. The near test (the separation guard runs on the near fleets only).
        bound = 2.0 * math.sqrt(longest2) * (1.0 + 1e-9) + d_min_m
        b = bound * 1.001 + 1e-6
        c_min = math.inf
        for p in range(pair_sq_m2.shape[1]):
            c_min = pair_sq_m2[e, p] if pair_sq_m2[e, p] < c_min else c_min
        near[e] = c_min < b * b
        if near[e]:
            near[e] = False
            p = 0
            for i in range(n):
                for j in range(i + 1, n):
                    dx = (xy[e, i, 0] - prev[e, i, 0]) - (xy[e, j, 0] - prev[e, j, 0])
                    dy = (xy[e, i, 1] - prev[e, i, 1]) - (xy[e, j, 1] - prev[e, j, 1])
                    r = (math.sqrt(dx * dx + dy * dy) + d_min_m) * 1.001 + 1e-6
                    if pair_sq_m2[e, p] < r * r:
                        near[e] = True
                    p += 1


clamp_command = compiled(_clamp_command)
after_smoothing = compiled(_after_smoothing)
"""The fleet step's loops compiled (numba), or the Python loops themselves (`SKYFLEET_JIT=0`)."""


class KinematicFleet:
    """N point-mass aircraft in the ENU frame (x east, y north, z up), metres and seconds.

    `num_envs = E` holds E independent fleets of N, every array with a leading env axis
    (E, N, …), stepped in one call (one Ruckig call over the 2·E·N axes, which are
    independent); None (the default) holds one fleet with (N, …) arrays, stepped as E = 1 of
    the same code."""

    def __init__(self, cfg: FlightConfig, n: int, dt_s: float, num_envs: int | None = None) -> None:
        if n < 1:
            raise ValueError(f"n = {n}: expected at least one aircraft")
        if not (dt_s > 0 and math.isfinite(dt_s)):
            raise ValueError(f"dt_s = {dt_s}: expected a positive slot length in seconds")
        if num_envs is not None and num_envs < 1:
            raise ValueError(f"num_envs = {num_envs}: expected at least 1")
        self.cfg = cfg
        self.n = n
        self.dt_s = dt_s
        self.num_envs = num_envs
        self._e = 1 if num_envs is None else num_envs
        self._lead: tuple[int, ...] = () if num_envs is None else (num_envs,)
        self.budget_m = cfg.v_max_mps * dt_s
        """C1 budget v_max·Δt: the farthest an aircraft may move in one slot, metres."""
        self._area = (cfg.area_x_m, cfg.area_y_m)
        self._hi_xy = np.array([cfg.area_x_m, cfg.area_y_m])
        self._smoother = RuckigSmoother(2 * n * self._e, dt_s, cfg.a_max_mps2, cfg.j_max_mps3)
        self._iu, self._ju = np.triu_indices(n, 1)
        self._zero_state()
        self._ready = False

    def _zero_state(self) -> None:
        lead, n = self._lead, self.n
        self.pos_enu_m = np.zeros((*lead, n, 3))
        """Positions (x, y, z), metres."""
        self.vel_enu_mps = np.zeros((*lead, n, 2))
        """Horizontal velocities (v_x, v_y), m/s."""
        self.acc_enu_mps2 = np.zeros((*lead, n, 2))
        """Horizontal accelerations (a_x, a_y), m/s²."""
        self.speed_mps = np.zeros((*lead, n))
        """Horizontal speeds ‖v‖, m/s."""
        self.held = np.zeros((*lead, n), dtype=bool)
        """Aircraft the separation guard kept at their previous position in the last step."""
        self.pushed = np.zeros((*lead, n), dtype=bool)
        """Aircraft the separation guard pushed apart (and did not hold) in the last step."""

    def reset(self, pos_enu_m: ArrayLike) -> None:
        """Place the fleet at rest at ``pos_enu_m`` (N, 3) (E fleets: (E, N, 3)); z is the
        quasi-static altitude.

        Raises ValueError if a position is outside the area or the altitude band, or two aircraft
        are closer than d_min.
        """
        pos = np.array(pos_enu_m, dtype=float)
        want = (*self._lead, self.n, 3)
        if pos.shape != want:
            raise ValueError(f"pos_enu_m has shape {pos.shape}: expected {want}")
        for p in pos.reshape(self._e, self.n, 3):
            self._check(p)
        cfg = self.cfg
        np.clip(pos[..., 0], 0.0, cfg.area_x_m, out=pos[..., 0])
        np.clip(pos[..., 1], 0.0, cfg.area_y_m, out=pos[..., 1])
        np.clip(pos[..., 2], cfg.altitude_min_m, cfg.altitude_max_m, out=pos[..., 2])
        self._zero_state()
        self.pos_enu_m = pos
        self._ready = True

    def _check(self, pos: FloatArray) -> None:
        cfg = self.cfg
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

    def step(self, cmd_vel_enu_mps: ArrayLike, pair_sq_m2: FloatArray | None = None) -> None:
        """Advance one slot towards the commanded horizontal velocities (N, 2) (E fleets:
        (E, N, 2)), m/s. `pair_sq_m2`: (E, P) squared distances of the pairs i < j at the
        current positions, if the caller has them (otherwise measured here)."""
        if not self._ready:
            raise RuntimeError("KinematicFleet.step called before reset")
        cfg = self.cfg
        e, n = self._e, self.n
        v_max = cfg.v_max_mps
        budget = self.budget_m
        cmd = np.asarray(cmd_vel_enu_mps, dtype=float)
        if cmd.shape != (*self._lead, n, 2):
            raise ValueError(
                f"cmd_vel_enu_mps has shape {cmd.shape}: expected {(*self._lead, n, 2)}"
            )
        cmd = np.ascontiguousarray(cmd).reshape(e * n, 2)
        prev = self.pos_enu_m.reshape(e, n, 3)
        vel0 = self.vel_enu_mps.reshape(e * n, 2)
        acc0 = self.acc_enu_mps2.reshape(e * n, 2)
        clamped = np.empty((e * n, 2))
        moving = clamp_command(cmd, vel0, acc0, v_max, clamped)
        if moving < 0:
            raise ValueError("cmd_vel_enu_mps contains a non-finite value")
        # 2. One Ruckig call for all 2·E·N axes, flattened [x0, y0, x1, y1, ...].
        if moving:
            p, v, a = self._smoother.step(prev[..., :2].ravel(), vel0.ravel(), acc0.ravel(),
                                          clamped.ravel())  # fmt: skip
            xy, vel, acc = p.reshape(e, n, 2), v.reshape(e, n, 2), a.reshape(e, n, 2)
        else:  # every axis at rest with a zero target: Ruckig leaves it where it is
            xy, vel, acc = prev[..., :2].copy(), np.zeros((e, n, 2)), np.zeros((e, n, 2))
        # 3-4. Speed and C1 clamps, the area boundary; which fleets have a near pair.
        c = pair_sq_m2
        if c is None:
            d = np.take(prev, self._iu, axis=1) - np.take(prev, self._ju, axis=1)
            c = np.einsum("epk,epk->ep", d, d)
        speed = np.empty((e, n))
        cand = np.empty((e, n, 3))
        near = np.empty(e, dtype=bool)
        after_smoothing(
            prev, xy, vel, acc, speed, cand, np.ascontiguousarray(c, dtype=np.float64), near,
            v_max, budget, *self._area, cfg.d_min_m,
        )  # fmt: skip
        # 5. Separation (C2), run per fleet only where some pair can come within d_min.
        held = np.zeros((e, n), dtype=bool)
        pushed = np.zeros((e, n), dtype=bool)
        pos = cand
        if np.count_nonzero(near):
            pos = cand.copy()
            for i in np.flatnonzero(near).tolist():
                pos[i], held[i], pushed[i] = enforce_separation(
                    prev[i], cand[i], cfg.d_min_m, budget, self._area
                )
            halt(held, vel, acc, speed)
        shape = self._lead
        self.pos_enu_m = pos.reshape(*shape, n, 3)
        self.vel_enu_mps = vel.reshape(*shape, n, 2)
        self.acc_enu_mps2 = acc.reshape(*shape, n, 2)
        self.speed_mps = speed.reshape(*shape, n)
        self.held = held.reshape(*shape, n)
        self.pushed = pushed.reshape(*shape, n)

    def propulsion_power_w(self) -> FloatArray:
        """Eq. 13 at each aircraft's current horizontal speed, (N,) (E fleets: (E, N)), W."""
        return propulsion_power_w(self.speed_mps, self.cfg)


__all__ = ["KinematicFleet"]
