"""Differential-drive dead reckoning of the axle midpoint from encoder count differences.

Per control step the count differences give the wheel rotations dtheta_R, dtheta_L; the
midpoint moves ds = r (dtheta_R + dtheta_L) / 2 along an arc that turns it by
dphi = r (dtheta_R - dtheta_L) / (2 b). The arc is integrated exactly (constant wheel
speeds within the step): the chord ds * sinc(dphi/2) is laid along phi + dphi/2.

Velocities are count differences over the last `window` steps divided by the time they
span (one count is r * 2 pi / CPR = 0.124 mm, so a single-step difference would be
quantised to 12 mm/s at 100 Hz; four steps bring that to 3 mm/s, for a 20 ms lag).
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass


def wrap_angle(a: float) -> float:
    """Angle in (-pi, pi]."""
    w = math.remainder(a, 2.0 * math.pi)
    return math.pi if w <= -math.pi else w


def arc_step(x: float, y: float, phi: float, ds: float, dphi: float) -> tuple[float, float, float]:
    """Pose after moving ds along an arc that turns the heading by dphi (exact)."""
    half = 0.5 * dphi
    chord = ds if abs(half) < 1e-9 else ds * math.sin(half) / half
    mid = phi + half
    return x + chord * math.cos(mid), y + chord * math.sin(mid), phi + dphi


@dataclass(frozen=True)
class OdometryState:
    t: float
    x: float
    y: float
    phi: float  # continuous (not wrapped): the integral of the turn rate
    v: float
    omega: float


class Odometry:
    """Encoder dead reckoning; the robot's only idea of where it is."""

    def __init__(self, r: float, b: float, rad_per_count: float,
                 start: tuple[float, float, float] = (0.0, 0.0, 0.0), window: int = 4):
        self.r, self.b, self.k = r, b, rad_per_count
        self.window = max(1, int(window))
        self.x, self.y, self.phi = (float(v) for v in start)
        self._hist: deque[tuple[float, int, int]] = deque(maxlen=self.window + 1)
        self.state = OdometryState(0.0, self.x, self.y, self.phi, 0.0, 0.0)

    def update(self, t: float, counts_r: int, counts_l: int) -> OdometryState:
        if self._hist:
            _, pr, pl = self._hist[-1]
            dr, dl = (counts_r - pr) * self.k, (counts_l - pl) * self.k
            ds = 0.5 * self.r * (dr + dl)
            dphi = self.r * (dr - dl) / (2.0 * self.b)
            self.x, self.y, self.phi = arc_step(self.x, self.y, self.phi, ds, dphi)
        self._hist.append((t, counts_r, counts_l))
        v = omega = 0.0
        t0, r0, l0 = self._hist[0]
        if t > t0:
            dr, dl = (counts_r - r0) * self.k, (counts_l - l0) * self.k
            span = t - t0
            v = 0.5 * self.r * (dr + dl) / span
            omega = self.r * (dr - dl) / (2.0 * self.b * span)
        self.state = OdometryState(t, self.x, self.y, self.phi, v, omega)
        return self.state
