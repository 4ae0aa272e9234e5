"""String stability of the CACC in theory: the transfer function predecessor -> follower.

The model behind docs/control.md ("String stability of the CACC"): a follower's commanded
acceleration u_i against its predecessor's, Gamma(s) = u_i / u_{i-1} (= q_i / q_{i-1} for
the positions), with this project's delays and lags:

    G(s)  = e^{-phi s} / (s^2 (tau s + 1))     u -> position: half a control period of hold
                                               (phi = dt/2), the inner loop's feed-forward
                                               low-pass (tau = 0.02 s, DERIVATIVE_TAU)
    V(s)  = e^{-lag s}                         odometry speed: centred half its window back
    D(s)  = e^{-theta s}                       the predecessor's state of step k-1 (theta = dt)
    A(s)  = V(s) s / (tau_f s + 1)             own acceleration from the odometry speed

    (1 + h s) u_i = kp e_i + kd de_i + F(s) u_{i-1}
    e_i  = q_{i-1} - q_i - h V s q_i            (the pose is predicted one period forward)
    de_i = D V s q_{i-1} - V s q_i - h A s q_i

    F = D / (tau s + 1)         ("cacc": the acceleration of the predecessor's torques, received:
                                the inner loop's output, half a period before it acts)
    F = D V s^2 G / (tau_f s + 1)   ("cacc_speed": its reported speed, differentiated)

    Gamma = (G (kp + kd D V s) + F) / (1 + h s + G (kp (1 + h V s) + kd (V s + h s A)))

String stable: |Gamma(j w)| <= 1 for every w. Without delays or lags (phi = theta = lag =
tau = 0, A = s) it is Ploeg's 1 / (1 + h s), stable for every h > 0.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

INNER_TAU = 0.02  # s: the inner loop's low-pass on dv_d/dt (robot_agent.controller.DERIVATIVE_TAU)
OMEGA = np.logspace(-3, 3, 20000)  # rad/s searched for the peak


@dataclass(frozen=True)
class CaccModel:
    kp: float
    kd: float
    theta: float  # s: delay of the predecessor's state
    phi: float  # s: actuation delay (zero-order hold)
    lag: float  # s: the odometry speed's delay
    tau: float = INNER_TAU
    tau_f: float = 0.1  # s: accel_filter
    variant: str = "cacc"  # or "cacc_speed"

    @classmethod
    def of(cls, sc) -> "CaccModel":
        """The model of a scenario's CACC (its gains, control period, odometry window, filter)."""
        c, dt = sc.control.cacc, sc.sim.control_period
        variant = sc.control.mode if sc.control.mode in ("cacc", "cacc_speed") else "cacc"
        return cls(c.kp, c.kd, theta=dt, phi=dt / 2, lag=0.5 * sc.control.velocity_window * dt,
                   tau_f=c.accel_filter, variant=variant)

    def gamma(self, h: float, w: np.ndarray = OMEGA) -> np.ndarray:
        """Gamma(j w) at time gap h."""
        s = 1j * w
        G = np.exp(-self.phi * s) / (s ** 2 * (self.tau * s + 1))
        V, D = np.exp(-self.lag * s), np.exp(-self.theta * s)
        A = V * s / (self.tau_f * s + 1)
        F = D / (self.tau * s + 1) if self.variant == "cacc" else D * V * s ** 2 * G / (self.tau_f * s + 1)
        num = G * (self.kp + self.kd * D * V * s) + F
        den = 1 + h * s + G * (self.kp * (1 + h * V * s) + self.kd * (V * s + h * s * A))
        return num / den

    def peak(self, h: float) -> float:
        """max over w of |Gamma(j w)|: above 1, some frequency grows down the string."""
        return float(np.abs(self.gamma(h)).max())

    def min_headway(self, tolerance: float = 1e-4, lo: float = 0.01, hi: float = 5.0) -> float:
        """The smallest h with peak <= 1 + tolerance (bisection; the peak falls with h)."""
        if self.peak(lo) <= 1 + tolerance:
            return lo
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            lo, hi = (lo, mid) if self.peak(mid) <= 1 + tolerance else (mid, hi)
        return hi
