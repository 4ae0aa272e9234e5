"""The player's clock: at which wall time a recorded message is due, under pause, resume,
single steps, seeks, rate changes and loops.

Pure: every method takes the wall time `now` (monotonic seconds) it applies at, so the
rules are tested without zenoh or sleeping. Simulation times are integer nanoseconds
(the recordings' `log_time`).

The mapping is `due(log) = wall0 + (log - sim0) / rate` while playing. It is anchored
(`start`) only when the first message at or after `--start` is in hand, so time spent
skipping to it never turns into a burst. A loop shifts `sim0` back by the loop's length
(`wrap`), so the next pass continues on the same line: no gap, no burst at the seam.
"""
from __future__ import annotations

import math


class Timeline:
    def __init__(self, rate: float, sim_ns: int, paused: bool = False):
        self.rate = rate  # 0 = as fast as possible
        self.sim0 = int(sim_ns)  # simulation time at wall0 (or the frozen position)
        self.wall0: float | None = None  # None: not running (not started yet, or paused)
        self.paused = paused

    @property
    def running(self) -> bool:
        return self.wall0 is not None and not self.paused

    def start(self, now: float) -> None:
        """Anchor the wall clock here (the first message in range is in hand)."""
        if self.wall0 is None and not self.paused:
            self.wall0 = now

    def position(self, now: float) -> int:
        """The simulation time the player is at."""
        if not self.running or self.rate == 0:
            return self.sim0
        return self.sim0 + int(round((now - self.wall0) * self.rate * 1e9))

    def due(self, log_ns: int) -> float:
        """Wall time a message of simulation time `log_ns` goes out (-inf: at once)."""
        if self.rate == 0 or self.wall0 is None:
            return -math.inf
        return self.wall0 + (log_ns - self.sim0) / 1e9 / self.rate

    def published(self, log_ns: int) -> None:
        """A message went out: where there is no running wall clock (paused and stepping,
        or --rate max) the position is the last message sent."""
        if not self.running or self.rate == 0:
            self.sim0 = max(self.sim0, int(log_ns))

    def pause(self, now: float) -> None:
        if not self.paused:
            self.sim0 = self.position(now)
            self.paused = True
            self.wall0 = None

    def resume(self, now: float) -> None:
        if self.paused:
            self.paused = False
            self.wall0 = now

    def seek(self, sim_ns: int, now: float) -> None:
        self.sim0 = int(sim_ns)
        self.wall0 = None if self.paused else now

    def set_rate(self, rate: float, now: float) -> None:
        self.sim0 = self.position(now)
        self.rate = rate
        if self.running:
            self.wall0 = now

    def wrap(self, loop_ns: int) -> None:
        """The next loop starts: its messages repeat the same log times, `loop_ns` later."""
        self.sim0 -= int(loop_ns)
