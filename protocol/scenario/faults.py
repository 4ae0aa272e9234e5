"""The fault schedule: which injected fault holds for which robot at what simulation time.

One module for every consumer (the robot core, the robot process, the coordinator, the
in-process runner), so a fault means the same in `platoon sweep` and in a distributed
run. A fault starts at simulation time `t` and holds for `duration` seconds (0: to the
end of the run); `kill` is permanent. Kinds:

- `kill`: the robot's software ends at `t`. Distributed, the coordinator SIGKILLs its
  process; in process, the robot is no longer stepped. Either way the world fails it at
  the first step it does not answer (from then on braked to a stop or coasting,
  `sim.failed_robot`, by `world.motor.failed_robot_torques`) and its ring follower
  loses it.
- `freeze_encoder`: the robot's encoder counts hold their value.
- `comm_loss`: the robot does not hear its ring neighbour (it still runs and is heard).
- `stall`: the robot stops answering, as a stopped or hung computer. Distributed, its
  process blocks in its first step at or after `t` for `duration` wall seconds (the
  simulated length then depends on the machine); in process, where there is no wall
  clock, it is not stepped for `duration` simulated seconds. The world fails it; when
  it answers again it rejoins at the current step, and in process it is handed the
  camera frames of the window then (a stopped process finds them in its socket).
- `slow`: each step of the robot takes `delay` more wall seconds for the window (the
  robot process sleeps); in process it has no effect, the loop having no wall clock.
- `link_loss`: the robot's network link is down for the window: it hears nothing
  (sensors, neighbour, camera frames are lost, not queued) and nobody hears it. The
  world and the follower see the same as for a stall; it rejoins the same way.
  Distributed, the robot process drops everything it receives and sends nothing for
  `duration` wall seconds from its first sensors at or after `t`.

Times are compared with a tolerance of 1 ns, so a fault at t = 0.07 s starts at step 7
of a 0.01 s period although 7 * 0.01 is not exactly 0.07 in floating point.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable

KINDS = ("kill", "freeze_encoder", "comm_loss", "stall", "slow", "link_loss")
SILENT = ("kill", "stall", "link_loss")  # kinds during which the robot does not answer (in process)
EPS = 1e-9  # s


@dataclass(frozen=True)
class Window:
    """One fault: `kind` on `robot` for simulation times in [start, end)."""

    kind: str
    robot: int
    start: float
    end: float  # math.inf: to the end of the run
    duration: float = 0.0  # as given (a stall's wall seconds in the robot process)
    delay: float = 0.0  # slow: wall seconds added to each step

    def holds(self, t: float) -> bool:
        return self.start <= t + EPS and t + EPS < self.end

    def started(self, t: float) -> bool:
        return self.start <= t + EPS


def window(fault) -> Window:
    """The Window of a scenario `Fault` (protocol.scenario.Fault)."""
    if fault.kind == "kill" or fault.duration <= 0:
        end = math.inf
    else:
        end = fault.t + fault.duration
    return Window(fault.kind, fault.robot, fault.t, end, fault.duration, getattr(fault, "delay", 0.0))


class FaultSchedule:
    """The faults of a scenario, queried by kind, robot and simulation time."""

    def __init__(self, faults: Iterable = ()):
        self.windows = sorted((window(f) for f in faults), key=lambda w: (w.start, w.robot, w.kind))

    @classmethod
    def of(cls, scenario) -> "FaultSchedule":
        return cls(scenario.faults)

    def active(self, kind: str, robot: int, t: float) -> bool:
        """Whether a `kind` fault holds for `robot` at simulation time `t`."""
        return any(w.kind == kind and w.robot == robot and w.holds(t) for w in self.windows)

    def silent(self, robot: int, t: float) -> str | None:
        """The kind (kill, stall, link_loss) that keeps `robot` from answering at `t`, else None."""
        for w in self.windows:
            if w.robot == robot and w.kind in SILENT and w.holds(t):
                return w.kind
        return None

    def of_kind(self, *kinds: str) -> list[Window]:
        """The windows of these kinds, by start time (the coordinator's kill list)."""
        return [w for w in self.windows if w.kind in kinds]

    def for_robot(self, robot: int) -> "FaultSchedule":
        sub = FaultSchedule()
        sub.windows = [w for w in self.windows if w.robot == robot]
        return sub

    def __bool__(self) -> bool:
        return bool(self.windows)
