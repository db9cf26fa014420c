"""Jerk-limited velocity smoothing with Ruckig: one instance, one DOF per horizontal axis.

The fleet's 2N axes (x and y of every aircraft, flattened as ``[x0, y0, x1, y1, …]``) share one
`ruckig.Ruckig` in the velocity control interface with independent axes
(`Synchronization.No`). Each call advances every axis by one slot Δt from the state passed in,
towards the commanded velocity with zero target acceleration, under per-axis |a| ≤ a_max and
|j| ≤ j_max. The state is passed in every call (not carried inside Ruckig), so a caller may
clamp, zero or reset any axis between calls.

Ruckig ignores ``max_velocity`` in the velocity interface; the speed limit v_max is the caller's
job (see `KinematicFleet`).
"""

from __future__ import annotations

import numpy as np
import ruckig
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


class RuckigError(RuntimeError):
    """Ruckig rejected the input or failed to compute a trajectory."""


class RuckigSmoother:
    """Advance ``n_axes`` independent jerk-limited velocity axes by ``dt_s`` per call."""

    def __init__(self, n_axes: int, dt_s: float, a_max_mps2: float, j_max_mps3: float) -> None:
        if n_axes < 1:
            raise ValueError(f"n_axes = {n_axes}: expected at least 1")
        if not (dt_s > 0 and np.isfinite(dt_s)):
            raise ValueError(f"dt_s = {dt_s}: expected a positive slot length")
        if not (a_max_mps2 > 0 and j_max_mps3 > 0):
            raise ValueError(
                f"a_max_mps2 = {a_max_mps2}, j_max_mps3 = {j_max_mps3}: expected positive limits"
            )
        self.n_axes = n_axes
        self.dt_s = dt_s
        self.a_max_mps2 = a_max_mps2
        self.j_max_mps3 = j_max_mps3
        self._otg = ruckig.Ruckig(n_axes, dt_s)
        self._inp = ruckig.InputParameter(n_axes)
        self._out = ruckig.OutputParameter(n_axes)
        inp = self._inp
        inp.control_interface = ruckig.ControlInterface.Velocity
        inp.synchronization = ruckig.Synchronization.No
        inp.max_acceleration = [float(a_max_mps2)] * n_axes
        inp.max_jerk = [float(j_max_mps3)] * n_axes
        # Unused by the velocity interface but validated by Ruckig: keep it finite and generous.
        inp.max_velocity = [1.0e6] * n_axes
        inp.target_acceleration = [0.0] * n_axes
        self.last_result: ruckig.Result = ruckig.Result.Finished
        """What Ruckig returned on the last call (Working: some axis still settling)."""

    def step(
        self,
        pos_m: FloatArray,
        vel_mps: FloatArray,
        acc_mps2: FloatArray,
        target_vel_mps: FloatArray,
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """State after Δt, as new (n_axes,) arrays (position, velocity, acceleration).

        Raises `RuckigError` (with Ruckig's result code) if no trajectory could be computed.
        """
        inp, out = self._inp, self._out
        inp.current_position = pos_m.tolist()
        inp.current_velocity = vel_mps.tolist()
        inp.current_acceleration = acc_mps2.tolist()
        inp.target_velocity = target_vel_mps.tolist()
        try:
            result = self._otg.update(inp, out)
        except ruckig.RuckigError as err:  # invalid input (non-finite values, bad limits)
            raise RuckigError(f"Ruckig update failed: {err}".strip()) from err
        if result != ruckig.Result.Working and result != ruckig.Result.Finished:
            raise RuckigError(
                f"Ruckig update failed with {result!r} (n_axes = {self.n_axes}, "
                f"dt = {self.dt_s} s, a_max = {self.a_max_mps2}, j_max = {self.j_max_mps3}; "
                f"max |v_target| = {np.max(np.abs(target_vel_mps)):.6g} m/s)"
            )
        self.last_result = result
        return (
            np.array(out.new_position, dtype=float),
            np.array(out.new_velocity, dtype=float),
            np.array(out.new_acceleration, dtype=float),
        )


__all__ = ["RuckigError", "RuckigSmoother"]
