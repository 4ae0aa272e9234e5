"""A spatial map of floor friction that the platoon shares (estimator.shared_map).

A robot measures mu only where its wheels slide (robot_agent.estimator); a scalar
estimate then holds that value everywhere, for the rest of the run, and the robots behind
learn the same patch by sliding on it themselves. The map keeps *where* each measurement
was made instead:

* an observation (`protocol.messages.FrictionObservation`, on the wire as it is) is one
  accepted slide sample: position (the robot's camera-aided axle position at the
  sample's time), mu, its standard deviation, who made it and when;
* a robot that slid on floor below CARRY_BELOW x nominal also marks the path it drives on
  from there at the mu it measured (`Carry`), for `estimator.map_carry` metres past its
  last such slide: the patch it found at a speed change is crossed at constant speed,
  which tells nothing, so without the marks the map would cover only a radius around
  the slide;
* every robot keeps a `FrictionMap` of its own observations and those the others publish
  (`NS/robot/{id}/friction`);
* `mu_at(x, y, t)` is the lowest of one blend per robot of the nominal mu (with the
  estimator's prior uncertainty, 20 %) and that robot's observations within `radius`: an
  inverse-variance mean whose observation weights fall linearly with distance (to 0 at
  `radius`) and with age (to 0 at `ttl`, when the entry is dropped), of the observations
  within CLUSTER_SIGMAS of the robot's lowest there (a sample across a patch's edge reads
  high and must not pull the patch up), each value less a margin (3 % for the robot's
  own, as its scalar estimate; `estimator.map_margin` for the others', whose tyres grip
  differently). One fresh sample outweighs the prior 44 to 1, so near a measurement the
  map says what was measured, and it returns to the nominal value towards `radius`, and
  everywhere once the measurements have aged out;
* `mu_ahead(pose, lookahead, t, curvature)` is the smallest of `mu_at` from the axle to
  `lookahead` metres along the arc being driven (the core passes the stopping distance
  plus `estimator.map_lookahead`): the limit comes down before the wheels reach a known
  patch, and back up as soon as they have left it.

No I/O: the robot's shell publishes the core's new observations and hands it the others'.
"""
from __future__ import annotations

import math

from platoon_sim.protocol.wire.messages import FrictionObservation as Observation
from platoon_sim.robot_agent.estimator import MARGIN_REL, PRIOR_REL, SAMPLE_REL

STEP_AHEAD = 0.05  # m between the points looked up ahead of the axle, and between carried marks
CLUSTER_SIGMAS = 2.0  # a robot's observations more than this many sigmas above its lowest nearby one are not used
CARRY_BELOW = 1.0 - 0.5 * PRIOR_REL  # a slide this far below the nominal mu starts marking the path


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

    def mu_at(self, x: float, y: float, t: float, observations: list[Observation] | None = None) -> float:
        """mu at (x, y) at time t: the nominal value where nothing fresh was measured nearby,
        else the lowest of the robots' blends (`_blend`). Per robot, because a sample whose
        force window straddled a patch's edge (part of it on the better floor) reads higher
        than the patch: another robot's edge sample must not pull up what this one measured
        inside, and of one robot's samples within `radius` only those within CLUSTER_SIGMAS
        of its lowest count."""
        r2 = self.radius * self.radius
        near: dict[int, list[tuple[float, float, float]]] = {}  # robot -> (weight, value used, sigma)
        for o in self.observations if observations is None else observations:
            dx, dy = x - o.x, y - o.y
            d2 = dx * dx + dy * dy
            age = t - o.t
            if d2 >= r2 or age >= self.ttl:
                continue
            w = (1.0 - math.sqrt(d2) / self.radius) * (1.0 - max(age, 0.0) / self.ttl) / (o.sigma * o.sigma)
            margin = self.margin_own if o.robot == self.owner else self.margin_others
            near.setdefault(o.robot, []).append((w, o.mu * (1.0 - margin), o.sigma))
        return min([self._blend(obs) for obs in near.values()], default=self.nominal)

    def _blend(self, near: list[tuple[float, float, float]]) -> float:
        """The inverse-variance mean of the nominal mu (as uncertain as the estimator's
        prior) and the weighted values within CLUSTER_SIGMAS of the lowest."""
        prior = 1.0 / (PRIOR_REL * self.nominal) ** 2
        low = min(v + CLUSTER_SIGMAS * s for _, v, s in near)
        wsum = sum(w for w, v, _ in near if v <= low)
        wmu = sum(w * v for w, v, _ in near if v <= low)
        return (prior * self.nominal + wmu) / (prior + wsum)

    def mu_ahead(self, x: float, y: float, phi: float, lookahead: float, t: float, curvature: float = 0.0) -> float:
        """The lowest mu from the axle (x, y) to `lookahead` metres ahead along the arc of
        `curvature` [1/m] leaving it at heading phi (the path the robot is driving)."""
        n = int(math.ceil(lookahead / STEP_AHEAD)) if lookahead > 0 else 0
        reach = lookahead + self.radius
        near = [o for o in self.observations if (o.x - x) ** 2 + (o.y - y) ** 2 < reach * reach]
        if not near:
            return self.nominal
        points, px, py, h = [(x, y)], x, y, phi
        for _ in range(n):  # the arc in chords of lookahead / n, each at its mid-heading
            ds = lookahead / n
            mid = h + 0.5 * curvature * ds
            px, py, h = px + ds * math.cos(mid), py + ds * math.sin(mid), h + curvature * ds
            points.append((px, py))
        return min(self.mu_at(a, b, t, near) for a, b in points)

    def lowest(self) -> float:
        """The lowest mu anybody measured (the nominal if lower or if nothing was)."""
        return min([self.nominal] + [o.mu for o in self.observations])


class Carry:
    """A robot that slid on floor below CARRY_BELOW x nominal marks the path it drives on
    from there at the mu it measured (the lowest filter mean since), one point every
    STEP_AHEAD of travel, for `length` metres past its last such slide (the lowest
    of the filter's means and of the samples, the samples no further than 3 sigma below). It learns mu only
    where its wheels slide, but the floor it crossed since is most likely the same patch
    (a patch is found at a speed change and crossed at constant speed, which tells nothing):
    the map then covers the whole patch it crossed, not a radius around the slide, at the
    cost of a low limit for up to `length` past the patch's far end."""

    def __init__(self, nominal: float, length: float):
        self.below = CARRY_BELOW * nominal
        self.sigma = SAMPLE_REL * nominal
        self.length = length
        self.mu: float | None = None
        self.left = 0.0
        self.last = (0.0, 0.0)

    def slid(self, sample: float, mean: float, x: float, y: float) -> None:
        """An accepted slide sample, and the estimator's mean after it, at (x, y)."""
        if sample >= self.below or self.length <= 0:
            return
        if self.mu is None:
            self.mu, self.last = mean, (x, y)
        # the lowest sample too (within 3 sigma of the mean): the next stretch of the patch
        # may grip a little less than the mean of what was measured (texture)
        self.mu = min(self.mu, mean, max(sample, mean - 3.0 * self.sigma))
        self.left = self.length

    def step(self, x: float, y: float) -> float | None:
        """The mu to mark at (x, y) when the robot has moved STEP_AHEAD since the last mark."""
        if self.mu is None:
            return None
        d = math.hypot(x - self.last[0], y - self.last[1])
        if d < STEP_AHEAD:
            return None
        mu, self.last, self.left = self.mu, (x, y), self.left - d
        if self.left <= 0:
            self.mu = None
        return mu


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
