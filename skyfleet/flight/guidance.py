"""Trajectory guidance: what the horizontal part of an aircraft's continuous action means.

`flight.trajectory` selects it (`TRAJECTORIES`):

- ``"velocity"``: the action is the velocity command (v_x, v_y) itself, east and north, m/s;
- ``"orbit"``: the action is an orbit about the aircraft's station (where it was launched):
  (speed, radius) — a signed speed along the circle (+: counter-clockwise seen from above)
  and the circle's radius. `orbit_velocity` turns it into the velocity command at the
  aircraft's current position, the way an autopilot flies MAV_CMD_DO_ORBIT: a tangential part
  that circles the station, and a radial part that closes the distance to the circle.

Speed and radius are the action; the circle stays about the station, so the fleet keeps the
stations' coverage and separation while it flies at the speed that costs least propulsion
power (docs/paper-deviations.md, "Trajectories as orbits about the station").
"""

from __future__ import annotations

import math

import numpy as np

from skyfleet.jit import compiled

TRAJECTORIES = ("velocity", "orbit")

ORBIT_GAIN_PER_S = 0.5
"""Radial closing rate: the radial speed is this times the distance to the circle (1/s),
clamped to v_max. At 0.5/s a 2.5 s slot closes 125 % of the gap, so the error shrinks by a
factor of 4 a slot, alternating in sign; the SIL stream at 10 Hz closes it smoothly."""


def _orbit_rows(
    pos_xy: np.ndarray,
    station_xy: np.ndarray,
    speed_mps: np.ndarray,
    radius_m: np.ndarray,
    radius_cap_m: np.ndarray,
    period_s: float,
    v_max_mps: float,
    gain_per_s: float,
    out: np.ndarray,
) -> None:
    """`orbit_velocity` of R rows ((R, 2) positions and stations, (R,) speeds, radii and radius
    caps) into `out` (R, 2): the radius cut to [0, cap] and, for `period_s` > 0, the speed to
    ±radius/period (`velocity_command`), then the circle's command. One loop, compiled."""
    for i in range(pos_xy.shape[0]):
        radius = radius_m[i]
        radius = radius if radius > 0.0 else 0.0
        cap = radius_cap_m[i]
        radius = radius if radius < cap else cap
        speed = speed_mps[i]
        if period_s > 0:
            s_cap = radius / period_s
            speed = speed if speed > -s_cap else -s_cap
            speed = speed if speed < s_cap else s_cap
        dx = pos_xy[i, 0] - station_xy[i, 0]
        dy = pos_xy[i, 1] - station_xy[i, 1]
        r = np.hypot(dx, dy)
        if r > 1e-9:  # at the station the outward direction is +x
            out_x, out_y = dx / r, dy / r
        else:
            out_x, out_y = 1.0, 0.0
        reach = 0.0
        if radius > 0:
            reach = r / radius
            reach = reach if reach < 1.0 else 1.0
        tangential = speed * reach
        radial = gain_per_s * (radius - r)
        radial = radial if radial > -v_max_mps else -v_max_mps
        radial = radial if radial < v_max_mps else v_max_mps
        vx = radial * out_x - tangential * out_y
        vy = radial * out_y + tangential * out_x
        norm = np.hypot(vx, vy)
        scale = v_max_mps / (norm if norm > 1e-300 else 1e-300)
        scale = scale if scale < 1.0 else 1.0
        out[i, 0] = vx * scale
        out[i, 1] = vy * scale


orbit_rows = compiled(_orbit_rows)
"""`_orbit_rows` compiled (numba), or the Python loop itself where `SKYFLEET_JIT=0`."""


def _orbit(
    pos_xy: np.ndarray,
    station_xy: np.ndarray,
    speed_mps: np.ndarray | float,
    radius_m: np.ndarray | float,
    radius_cap_m: np.ndarray | float,
    period_s: float,
    v_max_mps: float,
    gain_per_s: float,
) -> np.ndarray:
    """`orbit_rows` over the arguments broadcast together, (…, 2)."""
    pos = np.asarray(pos_xy, np.float64)
    st = np.asarray(station_xy, np.float64)
    speed = np.asarray(speed_mps, np.float64)
    radius = np.asarray(radius_m, np.float64)
    cap = np.asarray(radius_cap_m, np.float64)
    shape = pos.shape[:-1]
    if not (st.shape[:-1] == speed.shape == radius.shape == cap.shape == shape):
        shape = np.broadcast_shapes(shape, st.shape[:-1], speed.shape, radius.shape, cap.shape)
        pos, st = (np.broadcast_to(x, (*shape, 2)) for x in (pos, st))
        speed, radius, cap = (np.broadcast_to(x, shape) for x in (speed, radius, cap))
    out = np.empty((*shape, 2))
    orbit_rows(  # (reshape copies only where an argument is not contiguous: the loop reads any)
        pos.reshape(-1, 2), st.reshape(-1, 2), speed.reshape(-1), radius.reshape(-1),
        cap.reshape(-1), float(period_s), float(v_max_mps), float(gain_per_s), out.reshape(-1, 2),
    )  # fmt: skip
    return out


def orbit_velocity(
    pos_xy: np.ndarray,
    station_xy: np.ndarray,
    speed_mps: np.ndarray,
    radius_m: np.ndarray,
    v_max_mps: float,
    gain_per_s: float = ORBIT_GAIN_PER_S,
) -> np.ndarray:
    """Velocity command (…, 2) that flies the circle of `radius_m` about `station_xy` at
    `speed_mps` (signed) from `pos_xy` (…, 2); every argument broadcasts over the leading
    axes. The tangential part grows with the distance from the station up to the radius
    (an aircraft at its station first moves out, along +x); the radial part is
    `gain_per_s` × (radius − distance). The result is clamped to ‖v‖ ≤ v_max. Speed 0 holds
    the aircraft on its circle (radius 0: at its station)."""
    return _orbit(pos_xy, station_xy, speed_mps, radius_m, np.inf, 0.0, v_max_mps, gain_per_s)


def orbit_radius_limit(station_xy: np.ndarray, d_min_m: float) -> np.ndarray:
    """The largest orbit radius (…, N) each aircraft may fly so that no two circles come
    closer than d_min: half of (horizontal distance to the nearest other station − d_min),
    at least 0 (inf for an aircraft alone). Two circles of radii r_i, r_j about stations D
    apart are at least D − r_i − r_j apart, and r_i, r_j ≤ (D − d_min)/2 makes that ≥ d_min.
    `station_xy` (…, N, 2)."""
    st = np.asarray(station_xy, np.float64)
    diff = st[..., :, None, :] - st[..., None, :, :]
    dist = np.hypot(diff[..., 0], diff[..., 1])
    n = st.shape[-2]
    dist[..., np.arange(n), np.arange(n)] = np.inf
    nearest = dist.min(axis=-1) if n > 1 else np.full(st.shape[:-1], np.inf)
    return np.maximum(0.5 * (nearest - d_min_m), 0.0)


def velocity_command(
    trajectory: str,
    action_xy: np.ndarray,
    pos_xy: np.ndarray,
    station_xy: np.ndarray,
    v_max_mps: float,
    radius_limit_m: np.ndarray | float = np.inf,
    period_s: float = 0.0,
) -> np.ndarray:
    """The velocity command (…, 2) of the horizontal action under `trajectory`, held for
    `period_s` (a slot). An orbit stays inside `radius_limit_m` (`orbit_radius_limit`: then
    no two circles come within d_min, so the separation guard does not fight the policy):
    a command held for a period flies a chord, which leaves a circle of radius r by up to
    √(r² + (v·period)²), so the radius is capped at limit/√2 and the speed at radius/period,
    which keeps that chord inside the limit for an aircraft on its circle. One that is still
    closing on a new radius can overshoot it (the radial part closes 125 % of the gap in a
    2.5 s slot); the separation guard then holds the pair."""
    if trajectory == "velocity":
        return np.asarray(action_xy, np.float64)
    a = np.asarray(action_xy, np.float64)
    cap = np.asarray(radius_limit_m, np.float64) / math.sqrt(2.0)
    return _orbit(
        pos_xy, station_xy, a[..., 0], a[..., 1], cap, period_s, v_max_mps, ORBIT_GAIN_PER_S
    )


__all__ = [
    "ORBIT_GAIN_PER_S",
    "TRAJECTORIES",
    "orbit_radius_limit",
    "orbit_velocity",
    "velocity_command",
]
