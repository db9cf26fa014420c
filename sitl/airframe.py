"""The JSBSim F450 quadrotor, behind one SI boundary.

JSBSim works in feet, pounds and slugs; this module is the only place those units appear.
Everything it returns is SI, in named frames: geodetic (deg, m), NED (m, m/s), body FRD
(rad/s), Euler angles (rad).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import jsbsim

FT_M = 0.3048
"""Metres per foot."""

MODEL_ROOT = Path(__file__).resolve().parent / "models"
"""JSBSim root holding `aircraft/F450` (the shipped model, trimmed) and `engine/`."""

ESC_PROPS = ("fcs/cmdEscFR_nd", "fcs/cmdEscAL_nd", "fcs/cmdEscFL_nd", "fcs/cmdEscAR_nd")
"""ESC commands, normalised 0..1, in the model's motor order: front-right, aft-left,
front-left, aft-right (FR and AL spin one way, FL and AR the other)."""

GEAR_HEIGHT_M = 0.1524
"""Height of the CG above the ground when the gear rests on it (Gear.xml contact z)."""

MASS_KG = 1.4
"""Empty weight in Mass.xml."""


@dataclass(frozen=True)
class AirframeConfig:
    """How the flight model is stepped."""

    physics_hz: float = 250.0
    """JSBSim integration rate, Hz (the controller's rate loop runs at the same rate)."""

    def __post_init__(self) -> None:
        if not (100.0 <= self.physics_hz <= 2000.0):
            raise ValueError(f"physics_hz = {self.physics_hz}: must be in [100, 2000] Hz")


class Airframe:
    """One JSBSim F450. `reset_*` places it; `step(esc)` advances one physics step."""

    def __init__(
        self,
        config: AirframeConfig,
        lat_deg: float,
        lon_deg: float,
        ground_alt_m: float,
        agl_m: float,
        yaw_rad: float = 0.0,
    ) -> None:
        self.config = config
        self.dt_s = 1.0 / config.physics_hz
        self.fdm = fdm = _load_f450()
        fdm.set_dt(self.dt_s)
        _initial_conditions(fdm, lat_deg, lon_deg, ground_alt_m, agl_m, yaw_rad)
        node = fdm.get_property_manager().get_node
        self._esc = [node(p) for p in ESC_PROPS]
        self._lat = node("position/lat-geod-deg")
        self._lon = node("position/long-gc-deg")
        self._h_sl = node("position/h-sl-ft")
        self._h_agl = node("position/h-agl-ft")
        self._vn = node("velocities/v-north-fps")
        self._ve = node("velocities/v-east-fps")
        self._vd = node("velocities/v-down-fps")
        self._phi = node("attitude/phi-rad")
        self._theta = node("attitude/theta-rad")
        self._psi = node("attitude/psi-rad")
        self._p = node("velocities/p-rad_sec")
        self._q = node("velocities/q-rad_sec")
        self._r = node("velocities/r-rad_sec")
        self._amps = [node(f"propulsion/engine[{i}]/current-amperes") for i in range(4)]
        self._run = fdm.run
        self.time_s = 0.0

    # --- one physics step -------------------------------------------------------------
    def step(self, fr: float, al: float, fl: float, ar: float) -> None:
        """Apply the four ESC commands (0..1, model order) and advance dt_s."""
        e = self._esc
        e[0].set_double_value(fr)
        e[1].set_double_value(al)
        e[2].set_double_value(fl)
        e[3].set_double_value(ar)
        self._run()
        self.time_s += self.dt_s

    # --- state, SI ---------------------------------------------------------------------
    def attitude_rad(self) -> tuple[float, float, float]:
        """(roll, pitch, yaw) Euler angles, rad, NED → body FRD."""
        return (
            self._phi.get_double_value(),
            self._theta.get_double_value(),
            self._psi.get_double_value(),
        )

    def rates_frd_rps(self) -> tuple[float, float, float]:
        """Body rates (p, q, r) about FRD axes, rad/s."""
        return self._p.get_double_value(), self._q.get_double_value(), self._r.get_double_value()

    def vel_ned_mps(self) -> tuple[float, float, float]:
        """Velocity over ground in NED, m/s."""
        return (
            self._vn.get_double_value() * FT_M,
            self._ve.get_double_value() * FT_M,
            self._vd.get_double_value() * FT_M,
        )

    def geodetic(self) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_m above sea level) of the CG."""
        return (
            self._lat.get_double_value(),
            self._lon.get_double_value(),
            self._h_sl.get_double_value() * FT_M,
        )

    def agl_m(self) -> float:
        """Height of the gear above the terrain, m (0 when resting on it)."""
        return self._h_agl.get_double_value() * FT_M - GEAR_HEIGHT_M

    def current_a(self) -> float:
        """Total motor current, A."""
        return sum(a.get_double_value() for a in self._amps)


def _load_f450():
    """A JSBSim executive with the F450 loaded."""
    # JSBSim prints its banner through std::cout; keep the vehicle's stdout for its own
    # one-line status by silencing fd 1 around construction and model load.
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        fdm = jsbsim.FGFDMExec(str(MODEL_ROOT), None)
        fdm.set_debug_level(0)
        if not fdm.load_model("F450"):
            raise RuntimeError(f"JSBSim could not load F450 from {MODEL_ROOT}")
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)
    return fdm


def _initial_conditions(fdm, lat_deg, lon_deg, ground_alt_m, agl_m, yaw_rad) -> None:
    """Place the model at rest: `agl_m` above the terrain, heading `yaw_rad`."""
    fdm["ic/lat-geod-deg"] = lat_deg
    fdm["ic/long-gc-deg"] = lon_deg
    fdm["ic/terrain-elevation-ft"] = ground_alt_m / FT_M
    fdm["ic/h-agl-ft"] = (max(agl_m, 0.0) + GEAR_HEIGHT_M) / FT_M
    fdm["ic/psi-true-deg"] = float(math.degrees(yaw_rad))
    for key in ("ic/u-fps", "ic/v-fps", "ic/w-fps", "ic/p-rad_sec", "ic/q-rad_sec", "ic/r-rad_sec"):
        fdm[key] = 0.0
    if not fdm.run_ic():
        raise RuntimeError("JSBSim rejected the initial conditions")
