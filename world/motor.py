"""Drive motor model: what torque reaches the wheel for a commanded torque.

Two models (``scenario.motor.model``):

* ``"ideal"``: an ideal torque source, the command passes through unchanged.
* ``"envelope"``: a current-limited DC motor. The torque is clipped to
  ``±motor_peak_torque`` (the drive's current limit) and, in the direction the wheel is
  already turning (motoring), to the motor line ``stall · (1 − |θ̇| / ω_no_load)``, which
  never goes below zero: beyond the no-load speed a motor cannot push any more. Torque
  against the direction of rotation (braking, regenerative) is only limited by the peak.

Everything is vectorised: arrays of any (matching) shape.
"""
from __future__ import annotations

import numpy as np

from protocol.params import RobotParams
from protocol.scenario import Motor as MotorConfig


def envelope_torque(tau_cmd: np.ndarray, wheel_rate: np.ndarray, peak: float, stall: float,
                    no_load_speed: float) -> np.ndarray:
    """Torque a current-limited DC motor delivers for ``tau_cmd`` at ``wheel_rate``."""
    tau_cmd = np.asarray(tau_cmd, dtype=float)
    wheel_rate = np.asarray(wheel_rate, dtype=float)
    # Available torque in the direction of rotation, from the motor line, never negative.
    line = np.maximum(stall * (1.0 - np.abs(wheel_rate) / no_load_speed), 0.0)
    motoring = tau_cmd * wheel_rate > 0.0
    limit = np.where(motoring, np.minimum(line, peak), peak)
    return np.clip(tau_cmd, -limit, limit)


class Motor:
    """The two drive motors of every robot; ``apply`` is called once per physics substep."""

    def __init__(self, params: RobotParams, cfg: MotorConfig) -> None:
        self.model = cfg.model
        self.peak = float(params.motor_peak_torque)
        self.stall = float(params.motor_stall_torque)
        self.no_load_speed = float(params.motor_no_load_speed)

    def apply(self, tau_cmd: np.ndarray, wheel_rate: np.ndarray) -> np.ndarray:
        """Applied torque for commanded torque ``tau_cmd`` at the current ``wheel_rate``."""
        if self.model == "ideal":
            return np.asarray(tau_cmd, dtype=float)
        return envelope_torque(tau_cmd, wheel_rate, self.peak, self.stall, self.no_load_speed)
