"""A spatial map of floor friction that the platoon shares (estimator.shared_map).

A robot measures mu only where its wheels slide (robot_agent.estimator); a scalar
estimate then holds that value everywhere, for the rest of the run, and the robots behind
learn the same patch by sliding on it themselves. The map keeps *where* each measurement
was made instead:

* an observation (`protocol.messages.FrictionObservation`, on the wire as it is) is one
  accepted slide sample: position (the robot's camera-aided axle position at the
  sample's time), mu, its standard deviation, who made it and when;
* every robot keeps a `FrictionMap` of its own observations and those the others publish
  (`NS/robot/{id}/friction`);
* `mu_at(x, y, t)` combines the nominal mu (with the estimator's prior uncertainty, 20 %)
  and the observations within `radius` of a point: an inverse-variance mean whose
  observation weights fall linearly with distance (to 0 at `radius`) and with age (to 0
  at `ttl`, when the entry is dropped), each value less a margin (3 % for the robot's own,
  as its scalar estimate; `estimator.map_margin` for the others', whose tyres grip
  differently). One fresh sample outweighs the prior 44 to 1, so near a measurement the
  map says what was measured, and it returns to the nominal value towards `radius`. So the estimate goes back up where nobody has measured low friction, and
  everywhere once the measurements have aged out;
* `mu_ahead(pose, lookahead, t)` is the smallest of `mu_at` from the axle to `lookahead`
  metres ahead along the heading: the limit comes down before the wheels reach a known
  patch, and back up as soon as they have left it.

No I/O: the robot's shell publishes the core's new observations and hands it the others'.
"""
from __future__ import annotations

import math

from platoon_sim.protocol.wire.messages import FrictionObservation as Observation
from platoon_sim.robot_agent.estimator import MARGIN_REL, PRIOR_REL

STEP_AHEAD = 0.05  # m between the points looked up ahead of the axle


class FrictionMap:
    """Observations by position, aged, combined into mu at any point (module docstring)."""

    def __init__(self, nominal: float, radius: float, ttl: float, owner: int = 0,
                 margin_own: float = MARGIN_REL, margin_others: float = MARGIN_REL):
        """Measured values are used lower by a relative margin: `margin_own` for the owner's
        (as the scalar estimate is: samples are noisy, and a limit exactly at the friction
        sits on the edge of a slide), `margin_others` for the other robots' (their tyres
        grip differently: what slid under one robot's wheels holds a little more or less
        under another's)."""
        if radius <= 0 or ttl <= 0:
            raise ValueError("the map needs radius > 0 and ttl > 0")
        self.nominal = nominal
        self.owner = owner
        self.margin_own, self.margin_others = margin_own, margin_others
        self.radius = radius
        self.ttl = ttl
        self.observations: list[Observation] = []

    def add(self, obs: Observation) -> None:
        if obs.sigma > 0 and math.isfinite(obs.mu) and obs.mu > 0:
            self.observations.append(obs)

    def expire(self, t: float) -> None:
        """Forget observations older than ttl."""
        self.observations = [o for o in self.observations if t - o.t < self.ttl]

    def mu_at(self, x: float, y: float, t: float) -> float:
        """mu at (x, y) at time t: the nominal value where nothing fresh was measured nearby."""
        wsum = wmu = 0.0
        prior = 1.0 / (PRIOR_REL * self.nominal) ** 2  # the nominal mu, as uncertain as the estimator's prior
        r2 = self.radius * self.radius
        for o in self.observations:
            dx, dy = x - o.x, y - o.y
            d2 = dx * dx + dy * dy
            age = t - o.t
            if d2 >= r2 or age >= self.ttl:
                continue
            w = (1.0 - math.sqrt(d2) / self.radius) * (1.0 - max(age, 0.0) / self.ttl) / (o.sigma * o.sigma)
            margin = self.margin_own if o.robot == self.owner else self.margin_others
            wsum += w
            wmu += w * o.mu * (1.0 - margin)
        return (prior * self.nominal + wmu) / (prior + wsum)

    def mu_ahead(self, x: float, y: float, phi: float, lookahead: float, t: float) -> float:
        """The lowest mu from the axle (x, y) to `lookahead` metres ahead along phi."""
        c, s = math.cos(phi), math.sin(phi)
        n = int(math.ceil(lookahead / STEP_AHEAD)) if lookahead > 0 else 0
        ahead = [lookahead * i / n for i in range(n + 1)] if n else [0.0]
        return min(self.mu_at(x + a * c, y + a * s, t) for a in ahead)


MAP_DELAY_STEPS = 5  # other robots' observations are used this many control steps after they were made


class MapInbox:
    """Observations from other robots, applied in a fixed order a fixed number of steps
    after they were made, so that a lockstep run does not depend on when they arrived
    (in lockstep every robot has finished those steps, and published, long before)."""

    def __init__(self, delay_steps: int = MAP_DELAY_STEPS):
        self.delay = delay_steps
        self.pending: list[Observation] = []

    def put(self, obs: Observation) -> None:
        self.pending.append(obs)

    def due(self, step: int) -> list[Observation]:
        """Observations made at step <= step - delay, in (step, robot, t) order."""
        ready = sorted((o for o in self.pending if o.step <= step - self.delay), key=lambda o: (o.step, o.robot, o.t))
        if ready:
            self.pending = [o for o in self.pending if o.step > step - self.delay]
        return ready
