"""What the friction-circle claim on `curve-circle` counts on (docs/results.md, "Curved
paths"): the limit keeps the wheels inside safety x mu_nominal, so no wheel slips on a
floor whose grip is above that by the limiter's own error (the odometry's quantisation and
what is left of its lag: 0.5 %), and the limit needs safety < 1 to hold on a floor exactly
at mu_nominal. In-process runs of the 15 s scenario on a uniform floor, identical tyres.
"""
from __future__ import annotations

import numpy as np
import pytest

from platoon_sim.coordinator.inprocess import run_inprocess
from platoon_sim.coordinator.scenarios import load_scenario
from platoon_sim.robot_agent.reference import VelocityProfile

EXACT = ["surface.variation=0", "surface.wheel_grip_spread=0"]


def _slip(*sets: str) -> float:
    res = run_inprocess(load_scenario("curve-circle", EXACT + list(sets)), trace=False)
    return sum(r.slip_time for r in res.summary.robots.values())


def test_curve_circle_keeps_a_margin_below_the_circle():
    safety = load_scenario("curve-circle").limiter.safety
    assert safety < 1.0
    assert _slip() == 0.0  # a floor exactly at mu_nominal
    assert _slip("limiter.safety=1.0") > 0.5  # on the circle itself the wheels micro-slip


MARGIN = 1.005  # the limiter's own error, as a share of grip (docs/control.md, "The lag budget")


@pytest.mark.parametrize("mu, slips", [(0.234, False), (0.225, True)])
def test_no_slip_holds_down_to_safety_times_the_nominal_grip(mu, slips):
    """0.234 = 1.005 x 0.97 x 0.24: a floor above it keeps every wheel rolling, one 3 % below
    0.97 x 0.24 does not."""
    assert (_slip(f"surface.mu_s={mu}", f"surface.mu_k={mu}") > 0.0) is slips


@pytest.mark.parametrize("safety", [0.9, 0.8])
def test_the_margin_is_the_same_for_a_smaller_circle(safety):
    """The claim scales with the circle: safety x mu_nominal x 1.005 keeps every wheel rolling
    at safety 0.9 and 0.8 too (a smaller circle no longer costs the path), and a floor 3 %
    below safety x mu_nominal slides."""
    for ratio, slips in ((MARGIN, False), (0.97, True)):
        mu = ratio * safety * 0.24
        assert (_slip(f"limiter.safety={safety}", f"surface.mu_s={mu}", f"surface.mu_k={mu}") > 0.0) is slips, ratio


def _planned_path(sc, dt: float = 0.01) -> np.ndarray:
    """The leader's planned path: the profile integrated from its start pose (the arcs and
    straights of the scenario), as a polyline."""
    prof = VelocityProfile.from_scenario(sc)
    pose, out = sc.robots.start_poses()[0], []
    for k in range(int(round(sc.sim.duration / dt)) + 1):
        out.append(pose[:2])
        pose = prof.advance(pose, k * dt, (k + 1) * dt)
    return np.array(out)


def _distance(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Distance of each point from the polyline."""
    a, d = path[:-1], np.diff(path, axis=0)
    rel = points[:, None, :] - a[None, :, :]
    u = np.clip(np.einsum("pki,ki->pk", rel, d) / np.maximum(np.einsum("ki,ki->k", d, d), 1e-18), 0.0, 1.0)
    return np.hypot(*(rel - u[..., None] * d).transpose(2, 0, 1)).min(axis=1)


@pytest.mark.parametrize("safety, within", [(0.97, 0.045), (0.9, 0.065), (0.8, 0.10)])
def test_a_smaller_circle_slows_the_turn_instead_of_losing_the_path(safety, within):
    """With a smaller circle the limit leaves less longitudinal force in the turn, and the
    leader still turns with it: no wheel slips and it stays within centimetres of its
    planned arcs (the arcs begin with a step in curvature that no bounded force follows
    exactly: 3.7 cm at the bundled 0.97, 5.3 at 0.9, 8.8 at 0.8). Judged on the demanded
    torques' lateral share, it went straight off the first arc at 0.95 and below."""
    sc = load_scenario("curve-circle", [f"limiter.safety={safety}"])
    res = run_inprocess(sc)
    assert not res.trace["slipping"].any()
    off = _distance(res.trace["truth_pose"][:, 0, :2], _planned_path(sc))
    assert off.max() < within, f"the leader left its path by {off.max():.3f} m"
