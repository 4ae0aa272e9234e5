"""Curves as real multi-process runs: the friction-circle limit against the per-wheel one.

Expected positions come from the profile's geometry (its exact integral), not from stored
output.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from coordinator.scenarios import load_scenario
from robot_agent.reference import VelocityProfile
from tests.runtime_helpers import Recorded, Run

pytestmark = pytest.mark.integration


def path_end_points(name: str) -> np.ndarray:
    """Where each robot should stop: the leader at the end of its planned path, follower i
    (i - 1) spacings behind it along the final straight."""
    sc = load_scenario(name)
    prof = VelocityProfile.from_scenario(sc)
    x, y, phi = prof.advance(sc.robots.start_poses()[0], 0.0, sc.sim.duration)
    d = sc.robots.spacing
    return np.array([(x - i * d * math.cos(phi), y - i * d * math.sin(phi)) for i in range(sc.robots.count)])


def test_friction_circle_keeps_every_wheel_rolling_on_the_curve(tmp_path):
    per_wheel = Run(tmp_path, "curve", name="per-wheel")
    circle = Run(tmp_path, "curve-circle", name="circle")
    a, b = Recorded(per_wheel), Recorded(circle)
    assert a.slipping.any(), "the per-wheel limit (Eq. 4, longitudinal only) must slip on these arcs"
    assert not b.slipping.any(), "with the friction circle no wheel may slip, longitudinally or sideways"
    # the run says that the arcs were taken slower than the profile asks
    lowered = {e["robot"] for e in b.events if e["kind"] == "speed_lowered" and e["level"] == "warning"}
    assert lowered == {1, 2, 3}
    # and the tracking still reaches the end of the path
    assert b.t[-1] == pytest.approx(14.0), "the recording must hold the whole run"
    ends = path_end_points("curve-circle")
    final = np.column_stack((b.x[-1], b.y[-1]))
    assert np.hypot(*(final - ends).T).max() < 0.02, (final, ends)
