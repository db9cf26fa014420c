"""Cascaded multicopter controller: velocity → attitude → body rate → mixer → ESC.

Plain float arithmetic (one vehicle per process, so no arrays to vectorise; `math` on floats
is several times faster than numpy on 3-vectors). Frames: velocities NED (m/s), attitude
Euler NED→FRD (rad), body rates FRD (rad/s). The velocity loop runs at `vel_hz`, the
attitude and rate loops at the physics rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

G_MPS2 = 9.80665


def wrap_pi(a: float) -> float:
    """Angle wrapped into [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class ControlConfig:
    """Gains and limits of the cascade (tuned on the JSBSim F450 at 250 Hz)."""

    physics_hz: float = 250.0
    """Rate of the attitude and body-rate loops (= JSBSim rate), Hz."""
    vel_hz: float = 50.0
    """Rate of the velocity loop, Hz; must divide physics_hz."""
    kp_vel_xy: float = 2.0
    """Horizontal velocity P gain, (m/s²)/(m/s)."""
    ki_vel_xy: float = 0.4
    """Horizontal velocity I gain, (m/s²)/m."""
    kp_vel_z: float = 4.0
    """Vertical velocity P gain, (m/s²)/(m/s)."""
    ki_vel_z: float = 3.0
    """Vertical velocity I gain, (m/s²)/m."""
    kp_att: float = 7.0
    """Roll/pitch attitude P gain, (rad/s)/rad."""
    kp_yaw: float = 2.5
    """Yaw attitude P gain, (rad/s)/rad."""
    kp_rate_rp: float = 0.04
    """Roll/pitch rate P gain, ESC units per rad/s."""
    ki_rate_rp: float = 0.02
    """Roll/pitch rate I gain, ESC units per rad."""
    kp_rate_yaw: float = 0.15
    """Yaw rate P gain, ESC units per rad/s."""
    ki_rate_yaw: float = 0.05
    """Yaw rate I gain, ESC units per rad."""
    rate_max_rp_rps: float = 3.5
    """Roll/pitch body-rate limit, rad/s."""
    rate_max_yaw_rps: float = 1.5
    """Yaw-rate limit, rad/s."""
    hover_throttle: float = 0.41
    """Initial estimate of the hover ESC command (the vertical integrator learns the rest)."""
    accel_max_z_mps2: float = 6.0
    """Vertical acceleration command limit, m/s²."""
    drag_ff_per_m: float = 0.00706
    """Drag feed-forward k in a = k |v| v, 1/m: ½ ρ C_D S / m of the F450 model
    (ρ 1.225 kg/m³, C_D 1.0, S 0.016129 m², m 1.4 kg)."""

    def __post_init__(self) -> None:
        ratio = self.physics_hz / self.vel_hz
        if self.vel_hz <= 0 or abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(
                f"vel_hz = {self.vel_hz} must divide physics_hz = {self.physics_hz} "
                f"(ratio {ratio:.3f})"
            )
        if not (0.05 < self.hover_throttle < 0.95):
            raise ValueError(f"hover_throttle = {self.hover_throttle}: must be in (0.05, 0.95)")


class Controller:
    """State of the cascade. Call `velocity(...)` at vel_hz and `esc(...)` every physics step."""

    def __init__(self, config: ControlConfig) -> None:
        self.c = config
        self.dt_s = 1.0 / config.physics_hz
        self.vel_dt_s = 1.0 / config.vel_hz
        self.decimation = int(round(config.physics_hz / config.vel_hz))
        self.angle_max_rad = math.radians(45.0)
        self.reset()

    def reset(self) -> None:
        self.i_n = self.i_e = 0.0
        self.i_d = 0.0
        self.i_p = self.i_q = self.i_r = 0.0
        self.roll_sp = self.pitch_sp = 0.0
        self.yaw_sp: float | None = None
        self.yaw_rate_sp = 0.0
        self.thrust_mps2 = G_MPS2
        self.up_mps2 = G_MPS2
        self.throttle = 0.0

    def velocity(
        self,
        vel_sp_ned: tuple[float, float, float],
        vel_ned: tuple[float, float, float],
        yaw_rad: float,
        yaw_sp_rad: float | None,
        yaw_rate_sp_rps: float,
        roll_rad: float,
        pitch_rad: float,
    ) -> None:
        """Velocity loop: NED velocity setpoint → roll/pitch/yaw-rate setpoints and thrust."""
        c = self.c
        dt = self.vel_dt_s
        en = vel_sp_ned[0] - vel_ned[0]
        ee = vel_sp_ned[1] - vel_ned[1]
        ed = vel_sp_ned[2] - vel_ned[2]
        a_xy_max = G_MPS2 * math.tan(self.angle_max_rad)
        speed = math.hypot(vel_ned[0], vel_ned[1])
        a_n = c.kp_vel_xy * en + self.i_n + c.drag_ff_per_m * speed * vel_ned[0]
        a_e = c.kp_vel_xy * ee + self.i_e + c.drag_ff_per_m * speed * vel_ned[1]
        a_d = c.kp_vel_z * ed + self.i_d
        a_xy = math.hypot(a_n, a_e)
        sat_xy = a_xy > a_xy_max
        if sat_xy:
            a_n *= a_xy_max / a_xy
            a_e *= a_xy_max / a_xy
        sat_z = abs(a_d) > c.accel_max_z_mps2
        a_d = max(-c.accel_max_z_mps2, min(c.accel_max_z_mps2, a_d))
        # Integrate with anti-windup (freeze while saturated).
        if not sat_xy:
            lim = 0.8 * a_xy_max
            self.i_n = max(-lim, min(lim, self.i_n + c.ki_vel_xy * en * dt))
            self.i_e = max(-lim, min(lim, self.i_e + c.ki_vel_xy * ee * dt))
        if not sat_z:
            self.i_d = max(-8.0, min(8.0, self.i_d + c.ki_vel_z * ed * dt))
        # Desired specific thrust vector t = a - g (NED); body z axis along -t.
        cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
        a_fwd = a_n * cy + a_e * sy
        a_right = -a_n * sy + a_e * cy
        up = G_MPS2 - a_d  # > 0: thrust needed along -down
        up = max(up, 1.0)
        self.pitch_sp = math.atan2(-a_fwd, up)
        self.roll_sp = math.atan2(a_right * math.cos(self.pitch_sp), up)
        self.thrust_mps2 = math.sqrt(a_fwd * a_fwd + a_right * a_right + up * up)
        self.up_mps2 = up
        self.yaw_sp = yaw_sp_rad
        self.yaw_rate_sp = yaw_rate_sp_rps

    def esc(
        self, roll: float, pitch: float, yaw: float, p: float, q: float, r: float
    ) -> tuple[float, float, float, float]:
        """Attitude + rate loops and mixer → ESC commands (FR, AL, FL, AR), 0..1.

        Runs every physics step, so clamps are written as comparisons (min/max calls cost
        more than the arithmetic here)."""
        c = self.c
        dt = self.dt_s
        rmax = c.rate_max_rp_rps
        p_sp = c.kp_att * (self.roll_sp - roll)
        p_sp = rmax if p_sp > rmax else (-rmax if p_sp < -rmax else p_sp)
        q_sp = c.kp_att * (self.pitch_sp - pitch)
        q_sp = rmax if q_sp > rmax else (-rmax if q_sp < -rmax else q_sp)
        if self.yaw_sp is not None:
            e = self.yaw_sp - yaw
            if e > math.pi:
                e -= 2.0 * math.pi
            elif e < -math.pi:
                e += 2.0 * math.pi
            r_sp = c.kp_yaw * e
        else:
            r_sp = self.yaw_rate_sp
        ymax = c.rate_max_yaw_rps
        r_sp = ymax if r_sp > ymax else (-ymax if r_sp < -ymax else r_sp)
        ep, eq, er = p_sp - p, q_sp - q, r_sp - r
        i_p = self.i_p + c.ki_rate_rp * ep * dt
        i_q = self.i_q + c.ki_rate_rp * eq * dt
        i_r = self.i_r + c.ki_rate_yaw * er * dt
        self.i_p = i_p = 0.05 if i_p > 0.05 else (-0.05 if i_p < -0.05 else i_p)
        self.i_q = i_q = 0.05 if i_q > 0.05 else (-0.05 if i_q < -0.05 else i_q)
        self.i_r = i_r = 0.05 if i_r > 0.05 else (-0.05 if i_r < -0.05 else i_r)
        u_roll = c.kp_rate_rp * ep + i_p
        u_pitch = c.kp_rate_rp * eq + i_q
        u_yaw = c.kp_rate_yaw * er + i_r
        u_yaw = 0.1 if u_yaw > 0.1 else (-0.1 if u_yaw < -0.1 else u_yaw)
        # Collective: thrust ∝ ESC², tilt-compensated by the actual attitude.
        tilt = math.cos(roll) * math.cos(pitch)
        if tilt < 0.5:
            tilt = 0.5
        t = self.up_mps2 / tilt / G_MPS2
        thr = c.hover_throttle * math.sqrt(t) if t > 0.0 else 0.0
        thr = 0.95 if thr > 0.95 else (0.05 if thr < 0.05 else thr)
        self.throttle = thr
        fr = thr - u_roll + u_pitch + u_yaw
        al = thr + u_roll - u_pitch + u_yaw
        fl = thr + u_roll + u_pitch - u_yaw
        ar = thr - u_roll - u_pitch - u_yaw
        return (
            1.0 if fr > 1.0 else (0.0 if fr < 0.0 else fr),
            1.0 if al > 1.0 else (0.0 if al < 0.0 else al),
            1.0 if fl > 1.0 else (0.0 if fl < 0.0 else fl),
            1.0 if ar > 1.0 else (0.0 if ar < 0.0 else ar),
        )
