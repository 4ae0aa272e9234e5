"""The paper's two-loop trajectory controller (Sec. 3) and the torque split.

Outer loop, Eq. (7), on the error E in the robot frame (Eq. 5):
    v_d = v_r cos(phi_e) + k_x x_e
    w_d = w_r + v_r (k_y y_e + k_phi sin(phi_e))
Inner loop, Eq. (8), PI with acceleration feed-forward:
    F     = m_eff dv_d/dt + kp_v v_e + ki_v int(v_e)
    tau_w = I_eff dw_d/dt + kp_w w_e + ki_w int(w_e)
m_eff and I_eff are the mass and the yaw inertia about the axle midpoint that the wheel
torques actually see while rolling (body plus the reflected spin inertia of the wheels,
2 I_wy / r^2 and 2 I_wy b^2 / r^2: here about half of the total), so that with the split
of Eq. (11) the rolling robot obeys m_eff dv/dt = F, I_eff dw/dt = tau_w exactly and the
feed-forward cancels the desired acceleration.
dv_d/dt and dw_d/dt are backward differences of v_d, w_d passed through a first-order
low-pass (time constant `derivative_tau`), which keeps the count quantisation in x_e,
y_e, phi_e from being differentiated into torque spikes. Each difference is bounded by
the acceleration the motors could produce at their peak torque (more feed-forward than
that cannot be delivered), and it is skipped when the reference changes source (virtual
-> neighbour, neighbour lost / back): such a jump is a step in the error, not a motion
to follow, and the feedback terms handle it.

Anti-windup (conditional integration): after the torques are limited, an error is not
integrated if integrating it would push a saturated wheel further into saturation, i.e.
if the integral's contribution to that wheel's torque has the sign of the wheel's
demand and the wheel's demand exceeded what it was given.

Torques, Eq. (11): tau_R = r/2 (F + tau_w / b), tau_L = r/2 (F - tau_w / b).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from platoon_sim.robot_agent.odometry import wrap_angle

DERIVATIVE_TAU = 0.02  # s, low-pass on the finite-difference derivatives of v_d, w_d


def tracking_error(ref: tuple[float, float, float], pose: tuple[float, float, float]) -> tuple[float, float, float]:
    """Eq. (5): the reference-minus-pose error rotated into the robot frame, phi_e wrapped."""
    xr, yr, phir = ref
    x, y, phi = pose
    c, s = math.cos(phi), math.sin(phi)
    dx, dy = xr - x, yr - y
    return c * dx + s * dy, -s * dx + c * dy, wrap_angle(phir - phi)


def split_torques(F: float, tau_w: float, r: float, b: float) -> tuple[float, float]:
    """Eq. (11): wheel torques (right, left) from the longitudinal force and the yaw torque."""
    return 0.5 * r * (F + tau_w / b), 0.5 * r * (F - tau_w / b)


def combine_torques(tau_r: float, tau_l: float, r: float, b: float) -> tuple[float, float]:
    """Inverse of Eq. (11): (F, tau_w) produced by wheel torques (right, left)."""
    return (tau_r + tau_l) / r, b * (tau_r - tau_l) / r


class OuterLoop:
    """Eq. (7)."""

    def __init__(self, k_x: float, k_y: float, k_phi: float):
        self.k_x, self.k_y, self.k_phi = k_x, k_y, k_phi

    def __call__(self, x_e: float, y_e: float, phi_e: float, v_r: float, w_r: float) -> tuple[float, float]:
        v_d = v_r * math.cos(phi_e) + self.k_x * x_e
        w_d = w_r + v_r * (self.k_y * y_e + self.k_phi * math.sin(phi_e))
        return v_d, w_d


@dataclass
class InnerOutput:
    F: float
    tau_w: float
    v_e: float
    w_e: float
    a_v: float  # filtered dv_d/dt
    a_w: float  # filtered dw_d/dt


class InnerLoop:
    """Eq. (8) with filtered feed-forward derivatives and conditional integration."""

    def __init__(self, m_eff: float, I_eff: float, kp_v: float, ki_v: float, kp_w: float, ki_w: float,
                 r: float, b: float, derivative_tau: float = DERIVATIVE_TAU,
                 a_max: float = math.inf, alpha_max: float = math.inf):
        self.m_eff, self.I_eff = m_eff, I_eff
        self.a_max, self.alpha_max = a_max, alpha_max  # bounds of the feed-forward accelerations
        self.kp_v, self.ki_v, self.kp_w, self.ki_w = kp_v, ki_v, kp_w, ki_w
        self.r, self.b = r, b
        self.derivative_tau = derivative_tau
        self.int_v = 0.0  # integral of v_e [m]
        self.int_w = 0.0  # integral of w_e [rad]
        self.a_v = self.a_w = 0.0
        self._prev: tuple[float, float] | None = None
        self.frozen_v = self.frozen_w = False  # whether the last integration was skipped

    def __call__(self, v_d: float, w_d: float, v: float, w: float, dt: float, rebase: bool = False) -> InnerOutput:
        """rebase: the reference changed source this step (a jump, not a motion): its
        derivative is not taken."""
        if self._prev is not None and dt > 0 and not rebase:
            beta = dt / (self.derivative_tau + dt)
            a_v = min(max((v_d - self._prev[0]) / dt, -self.a_max), self.a_max)
            a_w = min(max((w_d - self._prev[1]) / dt, -self.alpha_max), self.alpha_max)
            self.a_v += beta * (a_v - self.a_v)
            self.a_w += beta * (a_w - self.a_w)
        self._prev = (v_d, w_d)
        v_e, w_e = v_d - v, w_d - w
        F = self.m_eff * self.a_v + self.kp_v * v_e + self.ki_v * self.int_v
        tau_w = self.I_eff * self.a_w + self.kp_w * w_e + self.ki_w * self.int_w
        return InnerOutput(F, tau_w, v_e, w_e, self.a_v, self.a_w)

    def integrate(self, v_e: float, w_e: float, dt: float, sat_r: int = 0, sat_l: int = 0) -> None:
        """Integrate the errors of this step unless that winds a saturated wheel up.

        sat_r, sat_l: +1 / -1 when that wheel's demand was cut at the upper / lower limit,
        0 when it got what it asked for.
        """
        # change of each wheel's torque per unit of integral: F part (+, +), tau_w part (+, -)
        grow_v = (_sign(v_e), _sign(v_e))
        grow_w = (_sign(w_e), -_sign(w_e))
        self.frozen_v = _winds_up(grow_v, sat_r, sat_l)
        self.frozen_w = _winds_up(grow_w, sat_r, sat_l)
        if not self.frozen_v:
            self.int_v += v_e * dt
        if not self.frozen_w:
            self.int_w += w_e * dt

def _sign(x: float) -> int:
    return (x > 0) - (x < 0)


def _winds_up(grow: tuple[int, int], sat_r: int, sat_l: int) -> bool:
    return (sat_r != 0 and grow[0] == sat_r) or (sat_l != 0 and grow[1] == sat_l)
