"""The slip-avoiding torque limiter (paper Eq. 4 used as a saturation).

limit = safety * tau_max(mu), with mu = limiter.mu_nominal, or the online friction
estimate when limiter.adaptive. By default the estimate can only lower mu below
mu_nominal (a transient high estimate never loosens the limit); with
limiter.adaptive_above_nominal it may also raise it, for a floor better than believed. Modes:
* "per_wheel" (the paper): each wheel's torque is clipped to [-limit, +limit] on its own.
* "curvature": if either wheel exceeds the limit both torques are scaled by the same factor
  so that the larger one meets it; the ratio tau_R / tau_L, hence the commanded
  curvature of the acceleration, is kept.
Disabled, torques pass through (the reported limit is still the one that would apply).
`saturated_*` says a wheel's torque exceeded the limit (in curvature mode the smaller
wheel is scaled too but is reported saturated only if it exceeded the limit itself).
"""
from __future__ import annotations

from dataclasses import dataclass

from protocol.params import RobotParams
from protocol.scenario import Limiter as LimiterConfig


@dataclass(frozen=True)
class Limited:
    tau_r: float
    tau_l: float
    limit: float
    saturated_r: bool
    saturated_l: bool


def clip(x: float, lim: float) -> float:
    return -lim if x < -lim else lim if x > lim else x


class TorqueLimiter:
    def __init__(self, params: RobotParams, config: LimiterConfig):
        self.params = params
        self.enabled = config.enabled
        self.safety = config.safety
        self.mode = config.mode
        self.adaptive = config.adaptive
        self.mu_nominal = config.mu_nominal
        self.above_nominal = config.adaptive_above_nominal

    def mu(self, mu_estimate: float | None = None) -> float:
        """The mu the limit is computed from."""
        if self.adaptive and mu_estimate is not None and mu_estimate > 0:
            return mu_estimate if self.above_nominal else min(mu_estimate, self.mu_nominal)
        return self.mu_nominal

    def limit(self, mu_estimate: float | None = None) -> float:
        return self.safety * self.params.tau_max(self.mu(mu_estimate))

    def __call__(self, tau_r: float, tau_l: float, mu_estimate: float | None = None) -> Limited:
        lim = self.limit(mu_estimate)
        if not self.enabled:
            return Limited(tau_r, tau_l, lim, False, False)
        sat_r, sat_l = abs(tau_r) > lim, abs(tau_l) > lim
        if self.mode == "per_wheel":
            return Limited(clip(tau_r, lim), clip(tau_l, lim), lim, sat_r, sat_l)
        big = max(abs(tau_r), abs(tau_l))
        if big > lim:
            scale = lim / big
            # clip after scaling only so that rounding never puts a wheel an ulp past the limit
            tau_r, tau_l = clip(tau_r * scale, lim), clip(tau_l * scale, lim)
        return Limited(tau_r, tau_l, lim, sat_r, sat_l)
