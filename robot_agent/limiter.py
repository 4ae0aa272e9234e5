"""The slip-avoiding torque limiter (paper Eq. 4 used as a saturation, and its
friction-circle extension for curves).

limit = safety * tau_max(mu), with mu = limiter.mu_nominal, or the online friction
estimate when limiter.adaptive. By default the estimate can only lower mu below
mu_nominal (a transient high estimate never loosens the limit); with
limiter.adaptive_above_nominal it may also raise it, for a floor better than believed. Modes:
* "per_wheel" (the paper): each wheel's torque is clipped to [-limit, +limit] on its own.
* "curvature": if either wheel exceeds the limit both torques are scaled by the same factor
  so that the larger one meets it; the ratio tau_R / tau_L, hence the commanded
  curvature of the acceleration, is kept.
* "friction_circle": Eq. 4 bounds the longitudinal force alone; in a turn each wheel
  must also carry its share of the centripetal force, and the sum must stay inside the
  friction circle |(F_long, F_lat)| <= safety mu N. From the commanded motion (v, omega,
  d omega/dt) the lateral force per wheel is q = m_t |v omega + d domega| / 2; each
  wheel's longitudinal ground force, an affine function of the two torques while the
  wheels roll (`RollingForces`), is then bounded by sqrt((safety mu N)^2 - q^2), with q
  the share of the torques that are applied, not the demanded ones (`_bound`), and both
  q and the forces taken over the yaw rates from the odometry's to one horizon ahead (the
  odometry's lag plus the period: the lag budget).
  Where even the steady turn does not fit, the reference's speed is lowered
  (`speed_scale`, used by the reference). docs/control.md derives it.
Disabled, torques pass through (the reported limit is still the one that would apply).
`saturated_*` says a wheel's torque exceeded the limit (in curvature mode the smaller
wheel is scaled too but is reported saturated only if it exceeded the limit itself).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from platoon_sim.protocol.scenario.params import RobotParams
from platoon_sim.protocol.scenario.spec import Limiter as LimiterConfig


@dataclass(frozen=True)
class Limited:
    tau_r: float
    tau_l: float
    limit: float
    saturated_r: bool
    saturated_l: bool


@dataclass(frozen=True)
class Motion:
    """What the friction-circle limit needs to know about the motion.

    v, omega, domega: the commanded motion (the controller's v_d, omega_d and the rate of
    omega_d); v_meas, omega_meas: the odometry's, the state the torques act on.
    """

    v: float
    omega: float
    domega: float
    v_meas: float
    omega_meas: float


BISECTIONS = 12  # of the friction circle's bound: 2^-12 of the force left by the commanded turn
FIXED_POINT_PASSES = 4  # at most, of the clip over the yaw rates the clipped torques lead to: ~1e-5 N


def clip(x: float, lim: float) -> float:
    return -lim if x < -lim else lim if x > lim else x


def turn_forces(p: RobotParams, v: float, omega: float, domega: float = 0.0) -> tuple[float, float, float]:
    """Ground forces (F_R, F_L longitudinal, Q lateral total) that a rolling robot needs to
    move with axle-midpoint speed v, yaw rate omega, yaw acceleration domega and dv/dt = 0.

    Rigid body about the CoM (d ahead of the axle, wheels at (-d, -+b), frictionless caster):
        sum F_long = m_t (dv/dt - d omega^2)             (the CoM circles ahead of the axle)
        Q          = m_t (v omega + d domega)             (centripetal, CoM lateral speed d omega)
        b (F_R - F_L) = I_z domega + d Q                  (yaw about the CoM)
    """
    Q = p.m_t * (v * omega + p.d * domega)
    total = -p.m_t * p.d * omega * omega
    diff = (p.I_z * domega + p.d * Q) / p.b
    return 0.5 * (total + diff), 0.5 * (total - diff), Q


def speed_scale(p: RobotParams, radius: float, v: float, omega: float) -> float:
    """The factor g <= 1 by which (v, omega) must be scaled (same path curvature) for the
    steady turn to fit in friction circles of `radius` [N] per wheel, the lateral force
    shared equally. Steady-turn forces grow with g^2, so
        g^2 = radius / max_i |(F_i, Q/2)|  at (v, omega).
    """
    f_r, f_l, q = turn_forces(p, v, omega)
    need = max(math.hypot(f_r, 0.5 * q), math.hypot(f_l, 0.5 * q))
    if need <= radius or need <= 0.0:
        return 1.0
    return math.sqrt(max(radius, 0.0) / need)


class RollingForces:
    """Longitudinal ground force on each wheel while both roll, as an affine function of the
    torques at a given (v, omega):  F_R = a tau_R + c tau_L + f_R,  F_L = c tau_R + a tau_L + f_L.

    From the rolling dynamics (docs/model.md section 3),
        m_eff dv/dt     = (tau_R + tau_L)/r + m_t d omega^2
        I_eff domega/dt = b (tau_R - tau_L)/r - m_t d omega v
    and the wheel spin I_wy alpha_i = tau_i - r F_i with alpha_i = (dv/dt +- b domega/dt)/r.
    c is small (0.4 % of a here): the wheels' spin inertia couples them only through the body.
    """

    def __init__(self, p: RobotParams):
        self.p = p
        k = p.I_wy / p.r ** 3
        self.a = 1.0 / p.r - k * (1.0 / p.m_eff + p.b ** 2 / p.I_eff)
        self.c = -k * (1.0 / p.m_eff - p.b ** 2 / p.I_eff)
        # the derived parameters once (they are computed properties; the limiter calls these often)
        self._md, self._bmd, self._b, self._r = p.m_t * p.d, -p.b * p.m_t * p.d, p.b, p.r
        self._m_eff, self._I_eff, self._s = p.m_eff, p.I_eff, p.I_wy / p.r ** 2

    def offsets(self, v: float, omega: float) -> tuple[float, float]:
        """(f_R, f_L): the ground forces at zero torque, from the motion's own inertia terms."""
        dv0 = self._md * omega * omega / self._m_eff
        bdw0 = self._bmd * omega * v / self._I_eff
        s = self._s
        return -s * (dv0 + bdw0), -s * (dv0 - bdw0)

    def yaw_acceleration(self, tau_r: float, tau_l: float, v: float, omega: float) -> float:
        """domega/dt of the rolling robot under these torques."""
        return (self._b * (tau_r - tau_l) / self._r - self._md * omega * v) / self._I_eff

    def forces(self, tau_r: float, tau_l: float, v: float, omega: float) -> tuple[float, float]:
        f_r, f_l = self.offsets(v, omega)
        return self.a * tau_r + self.c * tau_l + f_r, self.c * tau_r + self.a * tau_l + f_l

    def clip(self, tau_r: float, tau_l: float, bound: float, v: float, omega: float,
             omega_ahead: float | None = None) -> tuple[float, float]:
        """The torques nearest (tau_r, tau_l), wheel by wheel, whose rolling forces satisfy
        |F_R|, |F_L| <= bound at omega and at omega_ahead (the offsets move with omega; the
        band is the intersection): a wheel within its band keeps its torque, a wheel outside
        is set on the band's edge (both at once: the 2x2 linear system)."""
        a, c = self.a, self.c
        f0 = self.offsets(v, omega)
        f1 = f0 if omega_ahead is None else self.offsets(v, omega_ahead)
        f_lo, f_hi = (min(f0[0], f1[0]), min(f0[1], f1[1])), (max(f0[0], f1[0]), max(f0[1], f1[1]))

        def band(i: int, other: float) -> tuple[float, float]:
            lo, hi = (-bound - f_lo[i] - c * other) / a, (bound - f_hi[i] - c * other) / a
            return (lo, hi) if lo <= hi else (0.5 * (lo + hi),) * 2  # bound below the offsets' spread

        def inside(i: int, tau: float, other: float) -> bool:
            lo, hi = band(i, other)
            return lo - 1e-15 <= tau <= hi + 1e-15

        t = (tau_r, tau_l)
        if inside(0, t[0], t[1]) and inside(1, t[1], t[0]):
            return t
        for i in (0, 1):  # one wheel on its edge, the other keeps its torque
            j = 1 - i
            lo, hi = band(i, t[j])
            ti = min(max(t[i], lo), hi)
            if inside(j, t[j], ti):
                return (ti, t[j]) if i == 0 else (t[j], ti)
        # both on their edges, each on the side its demand was beyond or nearest (a wheel just
        # inside its band can be pushed out by the other's clip, through c)
        s = [1.0 if t[i] > 0.5 * sum(band(i, t[1 - i])) else -1.0 for i in (0, 1)]
        rhs = [s[i] * bound - (f_hi[i] if s[i] > 0 else f_lo[i]) for i in (0, 1)]
        if bound < 0.5 * max(f_hi[0] - f_lo[0], f_hi[1] - f_lo[1]):
            rhs = [-0.5 * (f_hi[i] + f_lo[i]) for i in (0, 1)]
        det = a * a - c * c
        return (a * rhs[0] - c * rhs[1]) / det, (a * rhs[1] - c * rhs[0]) / det


class TorqueLimiter:
    def __init__(self, params: RobotParams, config: LimiterConfig, horizon: float = 0.0,
                 adaptive: bool | None = None):
        """horizon [s]: how far ahead of the measured omega the turn may be by the end of the
        control period (the odometry's lag plus the period; friction_circle only).
        adaptive: use the estimate passed in (default: limiter.adaptive; a shared friction
        map makes it true)."""
        self.params = params
        self.horizon = horizon
        self.enabled = config.enabled
        self.safety = config.safety
        self.mode = config.mode
        self.adaptive = config.adaptive if adaptive is None else adaptive
        self.mu_nominal = config.mu_nominal
        self.above_nominal = config.adaptive_above_nominal
        self.turn_share = config.turn_share
        self.rolling = RollingForces(params)
        self._d, self._half_m = params.d, 0.5 * params.m_t

    def mu(self, mu_estimate: float | None = None) -> float:
        """The mu the limit is computed from."""
        if self.adaptive and mu_estimate is not None and mu_estimate > 0:
            return mu_estimate if self.above_nominal else min(mu_estimate, self.mu_nominal)
        return self.mu_nominal

    def limit(self, mu_estimate: float | None = None) -> float:
        return self.safety * self.params.tau_max(self.mu(mu_estimate))

    def circle_radius(self, mu_estimate: float | None = None) -> float:
        """safety * mu N [N]: the friction circle each wheel is kept inside."""
        return self.safety * self.mu(mu_estimate) * self.params.normal_load

    @property
    def governs_speed(self) -> bool:
        return self.enabled and self.mode == "friction_circle"

    def speed_scale(self, v: float, omega: float, mu_estimate: float | None = None) -> float:
        """friction_circle mode: the factor the reference's (v, omega) is scaled by so that the
        steady turn takes at most `turn_share` of the friction circle (1 otherwise)."""
        if not self.governs_speed:
            return 1.0
        return speed_scale(self.params, self.turn_share * self.circle_radius(mu_estimate), v, omega)

    def omega_ahead(self, motion: Motion, tau_r: float, tau_l: float) -> float:
        """The yaw rate one horizon past the odometry's: where these torques take it by the end
        of the period from where it already is (docs/control.md, "The lag budget")."""
        v, w = motion.v_meas, motion.omega_meas
        return w + self.rolling.yaw_acceleration(tau_r, tau_l, v, w) * self.horizon

    def lateral_share(self, motion: Motion, tau_r: float = 0.0, tau_l: float = 0.0) -> float:
        """Lateral force per wheel [N] under these torques: the commanded turn's, or, if
        larger, the measured one's with the torques' own yaw acceleration, at the odometry's
        omega and one horizon ahead of it."""
        d = self._d
        v, w = motion.v_meas, motion.omega_meas
        dw = self.rolling.yaw_acceleration(tau_r, tau_l, v, w)
        measured = max(abs(v * w + d * dw), abs(v * (w + dw * self.horizon) + d * dw))
        return max(self.commanded_share(motion), self._half_m * measured)

    def commanded_share(self, motion: Motion) -> float:
        """Lateral force per wheel [N] of the commanded turn (v omega + d domega)."""
        return self._half_m * abs(motion.v * motion.omega + self._d * motion.domega)

    def worst_force(self, motion: Motion, tau_r: float, tau_l: float) -> float:
        """max_i |F_i| of these torques' rolling forces at the odometry's omega and ahead of it."""
        v, w = motion.v_meas, motion.omega_meas
        ends = (self.rolling.forces(tau_r, tau_l, v, w),
                self.rolling.forces(tau_r, tau_l, v, self.omega_ahead(motion, tau_r, tau_l)))
        return max(abs(f) for pair in ends for f in pair)

    def _applied(self, tau_r: float, tau_l: float, bound: float, motion: Motion) -> tuple[float, float]:
        """The torques clipped to `bound` over the yaw rates they lead to: the interval from
        the odometry's omega to omega_ahead of the clipped torques: a fixed point, the first
        pass ahead of the demand; each pass shrinks the error ~15x (the offsets move 0.2 N
        per rad/s, a torque difference moves omega_ahead 2.3 rad/s per N m)."""
        v, w = motion.v_meas, motion.omega_meas
        out = tau_r, tau_l
        for _ in range(FIXED_POINT_PASSES):
            last, out = out, self.rolling.clip(tau_r, tau_l, bound, v, w, self.omega_ahead(motion, *out))
            if abs(out[0] - last[0]) + abs(out[1] - last[1]) < 1e-9:  # 1e-8 N: converged
                break
        return out

    def _bound(self, radius: float, tau_r: float, tau_l: float, motion: Motion) -> tuple[float, tuple[float, float]]:
        """The longitudinal force per wheel the turn leaves inside the circle, and the torques
        clipped to it.

        The circle has to hold for the forces that occur: those of the torques that are
        applied, whose yaw acceleration sets the lateral share. Judged on the demanded
        torques, a hard turn-in's demand leaves no longitudinal force, hence no yaw moment:
        the robot cannot turn and leaves its path without a wheel slipping. So: the largest
        b whose clipped torques have F_i^2 + q^2 <= radius^2 on both wheels at both ends of
        the lag interval, by bisection between the demanded torques' bound and the
        commanded turn's (or below the former)."""

        def left(q: float) -> float:
            return math.sqrt(max(radius * radius - q * q, 0.0))

        def fits(b: float) -> bool:
            t = self._applied(tau_r, tau_l, b, motion)
            return self.worst_force(motion, *t) ** 2 + self.lateral_share(motion, *t) ** 2 <= radius * radius

        start = left(self.lateral_share(motion, tau_r, tau_l))
        first = self._applied(tau_r, tau_l, start, motion)
        if first == (tau_r, tau_l):
            return start, first  # nothing clipped: the demanded torques are the applied ones
        top = left(self.commanded_share(motion))
        lo, hi = (start, top) if fits(start) else (0.0, start)
        for _ in range(BISECTIONS):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if fits(mid) else (lo, mid)
        return lo, self._applied(tau_r, tau_l, lo, motion)

    def __call__(self, tau_r: float, tau_l: float, mu_estimate: float | None = None,
                 motion: Motion | None = None) -> Limited:
        if self.mode == "friction_circle":
            return self._circle(tau_r, tau_l, mu_estimate, motion)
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

    def _circle(self, tau_r: float, tau_l: float, mu_estimate: float | None, motion: Motion | None) -> Limited:
        radius = self.circle_radius(mu_estimate)
        if motion is None:  # no motion known: Eq. 4's bound on a straight line
            bound, (out_r, out_l) = radius, self.rolling.clip(tau_r, tau_l, radius, 0.0, 0.0)
        else:
            bound, (out_r, out_l) = self._bound(radius, tau_r, tau_l, motion)
        limit = bound / (self.rolling.a + self.rolling.c)  # as a torque, Eq. 4's way (equal torques)
        if not self.enabled:
            return Limited(tau_r, tau_l, limit, False, False)
        return Limited(out_r, out_l, limit, out_r != tau_r, out_l != tau_l)
