"""A path as a polyline of poses with their arc length: where a predecessor has been, or
where a virtual reference goes, looked up by distance along it.

Used by the path-following reference (`robots.follow = "path"`): a follower tracks the
point `gap` behind its predecessor *along the predecessor's own path*, with the heading
and the curvature the predecessor had there, instead of the predecessor's pose moved back
along its current heading (which cuts the corner of every arc).

Before its first pose the path is taken to continue straight back along the first
heading (robots start in a column), after its last straight on along the last heading.
"""
from __future__ import annotations

import bisect
import math

KAPPA_MIN_SPEED = 0.05  # m/s; below it a pose's omega / v says nothing about the curvature


def curvature(v: float, omega: float) -> float:
    """Path curvature omega / v of a moving pose (0 when nearly at rest)."""
    return omega / v if abs(v) > KAPPA_MIN_SPEED else 0.0


class Polyline:
    """Poses (x, y, phi) with curvature, and s: their cumulative arc length (chord sums).
    phi is kept continuous (unwrapped), so interpolation never goes the long way round."""

    def __init__(self) -> None:
        self.s: list[float] = []
        self.x: list[float] = []
        self.y: list[float] = []
        self.phi: list[float] = []
        self.kappa: list[float] = []
        self.t: list[float] = []

    def __len__(self) -> int:
        return len(self.s)

    @property
    def s_end(self) -> float:
        return self.s[-1] if self.s else 0.0

    def append(self, t: float, x: float, y: float, phi: float, kappa: float) -> None:
        """Add the next pose. A pose behind the last one (the robot backed up, e.g. after
        overshooting a stop) takes the path back: the poses it retreated past are dropped, so
        that arc length is distance along the path, not distance travelled."""
        while len(self.s) > 1 and ((x - self.x[-1]) * math.cos(self.phi[-1])
                                   + (y - self.y[-1]) * math.sin(self.phi[-1])) < 0.0:
            for lst in (self.s, self.x, self.y, self.phi, self.kappa, self.t):
                lst.pop()
        if self.s:
            phi = self.phi[-1] + math.remainder(phi - self.phi[-1], 2.0 * math.pi)
            self.s.append(self.s[-1] + math.hypot(x - self.x[-1], y - self.y[-1]))
        else:
            self.s.append(0.0)
        self.t.append(t)
        self.x.append(x)
        self.y.append(y)
        self.phi.append(phi)
        self.kappa.append(kappa)

    def distance_to_end(self, x: float, y: float) -> float:
        """Arc length at a point just past the last pose (the head of a moving predecessor)."""
        return self.s_end + math.hypot(x - self.x[-1], y - self.y[-1])

    def at(self, s: float) -> tuple[float, float, float, float]:
        """(x, y, phi, kappa) at arc length s, linear between poses, straight beyond the ends."""
        if not self.s:
            raise ValueError("empty path")
        if s <= self.s[0]:
            back = self.s[0] - s
            c, sn = math.cos(self.phi[0]), math.sin(self.phi[0])
            return self.x[0] - back * c, self.y[0] - back * sn, self.phi[0], 0.0
        if s >= self.s[-1]:
            ahead = s - self.s[-1]
            c, sn = math.cos(self.phi[-1]), math.sin(self.phi[-1])
            return self.x[-1] + ahead * c, self.y[-1] + ahead * sn, self.phi[-1], self.kappa[-1]
        i = bisect.bisect_right(self.s, s) - 1
        span = self.s[i + 1] - self.s[i]
        a = (s - self.s[i]) / span if span > 0 else 0.0
        return (self.x[i] + a * (self.x[i + 1] - self.x[i]), self.y[i] + a * (self.y[i + 1] - self.y[i]),
                self.phi[i] + a * (self.phi[i + 1] - self.phi[i]),
                self.kappa[i] + a * (self.kappa[i + 1] - self.kappa[i]))

    def project(self, x: float, y: float, near: float, window: float = 0.5) -> float:
        """Arc length of the point of the path closest to (x, y), looked for within `window`
        metres of arc length around `near` (and on the straight extension behind the start)."""
        lo = max(bisect.bisect_left(self.s, near - window) - 1, 0)
        hi = min(bisect.bisect_right(self.s, near + window), len(self.s) - 1)
        best_s, best_d = self.s[0], math.inf
        if lo == 0:  # the straight line behind the first pose
            c, sn = math.cos(self.phi[0]), math.sin(self.phi[0])
            along = min((x - self.x[0]) * c + (y - self.y[0]) * sn, 0.0)
            px, py = self.x[0] + along * c, self.y[0] + along * sn
            best_s, best_d = self.s[0] + along, math.hypot(x - px, y - py)
        for i in range(lo, hi):
            ax, ay = self.x[i], self.y[i]
            dx, dy = self.x[i + 1] - ax, self.y[i + 1] - ay
            L2 = dx * dx + dy * dy
            a = 0.0 if L2 <= 0 else min(max(((x - ax) * dx + (y - ay) * dy) / L2, 0.0), 1.0)
            d = math.hypot(x - ax - a * dx, y - ay - a * dy)
            if d < best_d:
                best_s, best_d = self.s[i] + a * (self.s[i + 1] - self.s[i]), d
        return best_s

    def trim(self, s_min: float) -> None:
        """Forget poses wholly behind arc length s_min (keeps one before it)."""
        i = bisect.bisect_right(self.s, s_min) - 1
        if i > 256:  # in chunks: deleting from the front of a list is O(n)
            for lst in (self.s, self.x, self.y, self.phi, self.kappa, self.t):
                del lst[:i]

