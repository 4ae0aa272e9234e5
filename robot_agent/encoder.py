"""Quadrature encoder model: counts = floor(theta * CPR / 2 pi) of the true wheel angle.

A `freeze_encoder` fault stops the counter: while frozen the counts hold their value, and
the counts the wheel turned meanwhile are lost (the counter resumes from the held value,
it does not jump), as when an encoder line drops out.
"""
from __future__ import annotations

import math


#: counts; an angle this close below a count boundary reads as on it, so that an angle of
#: exactly n counts is n despite the rounding of theta * cpr / 2 pi (1e-12 rad: harmless)
BOUNDARY_TOLERANCE = 1e-9


def counts_of(theta: float, cpr: int) -> int:
    """Encoder reading of a wheel angle [rad]: floor(theta * cpr / 2 pi)."""
    return math.floor(theta * cpr / (2.0 * math.pi) + BOUNDARY_TOLERANCE)


class Encoder:
    """The two wheel encoders of one robot."""

    def __init__(self, cpr: int):
        if cpr <= 0:
            raise ValueError("encoder CPR must be positive")
        self.cpr = int(cpr)
        self.rad_per_count = 2.0 * math.pi / self.cpr
        self._lost = [0, 0]  # counts lost while frozen (right, left)
        self._held: list[int] | None = None  # counts shown while frozen
        self.counts = (0, 0)

    def read(self, theta_r: float, theta_l: float, frozen: bool = False) -> tuple[int, int]:
        """Counts (right, left) for the true angles; `frozen` holds the last reading."""
        true = (counts_of(theta_r, self.cpr), counts_of(theta_l, self.cpr))
        if frozen:
            if self._held is None:
                self._held = list(self.counts)
            self.counts = (self._held[0], self._held[1])
            self._lost = [true[0] - self._held[0], true[1] - self._held[1]]
            return self.counts
        self._held = None
        self.counts = (true[0] - self._lost[0], true[1] - self._lost[1])
        return self.counts

    def angles(self, counts: tuple[int, int] | None = None) -> tuple[float, float]:
        """Wheel angles [rad] the counts stand for."""
        c = self.counts if counts is None else counts
        return c[0] * self.rad_per_count, c[1] * self.rad_per_count
