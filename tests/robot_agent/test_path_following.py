"""Followers on their predecessor's path (robots.follow): the geometry of the reference,
and that the straight paper scenarios are bit-for-bit what they were."""
from __future__ import annotations

import math

import numpy as np
import pytest

from platoon_sim.coordinator.inprocess import run_inprocess
from platoon_sim.coordinator.scenarios import load_scenario
from platoon_sim.protocol.wire.messages import Pose
from platoon_sim.protocol.scenario.spec import from_dict
from platoon_sim.robot_agent.path import Polyline
from platoon_sim.robot_agent.reference import ReferenceGenerator

R = 0.5  # radius of the predecessor's circle [m]
V = 0.4


def circle_pose(k: int, dt: float = 0.01) -> Pose:
    """The predecessor driving a left circle of radius R at V, centred on (0, R)."""
    th = V * k * dt / R
    return Pose(step=k, t=k * dt, x=R * math.sin(th), y=R - R * math.cos(th), phi=th, v=V, omega=V / R)


def test_polyline_arc_length_and_lookup():
    path = Polyline()
    for k in range(0, 200):
        p = circle_pose(k)
        path.append(p.t, p.x, p.y, p.phi, 1.0 / R)
    # chords of 4 mm on a 0.5 m circle: the arc length to 1e-5
    assert path.s_end == pytest.approx(V * 199 * 0.01, rel=1e-5)
    x, y, phi, kappa = path.at(0.3)
    th = 0.3 / R
    assert (x, y) == pytest.approx((R * math.sin(th), R - R * math.cos(th)), abs=1e-5)
    assert phi == pytest.approx(th, abs=1e-4) and kappa == pytest.approx(1 / R)
    # straight on behind the start, along the first heading
    assert path.at(-0.2)[:3] == pytest.approx((-0.2, 0.0, 0.0))
    # the point closest to a point off the path, by arc length
    assert path.project(1.2 * R * math.sin(th), R - 1.2 * R * math.cos(th), near=0.25) == pytest.approx(0.3, abs=1e-4)


def test_polyline_backing_up_shortens_the_path():
    """A predecessor that overshoots a stop and backs up: arc length is distance along the path."""
    path = Polyline()
    for x in np.arange(0.0, 1.0001, 0.01):
        path.append(x, float(x), 0.0, 0.0, 0.0)
    for x in np.arange(0.99, 0.89, -0.01):  # backs up 10 cm, still facing +x
        path.append(2.0 - x, float(x), 0.0, 0.0, 0.0)
    assert path.s_end == pytest.approx(0.9, abs=1e-9)
    assert path.distance_to_end(0.9, 0.0) == pytest.approx(0.9)


def test_follower_reference_is_on_the_predecessors_circle():
    """On a circle the reference delta behind along the path is on the circle (not inside it,
    as the heading offset puts it), heading tangent, feed-forward turn rate v_r / R."""
    delta = 0.6
    sc = from_dict({"robots": {"count": 2, "spacing": delta, "topology": "chain", "follow": "path",
                               "coordination_start": 0.0},
                    "profile": {"t": [0.0, 10.0], "v": [V, V], "omega": [V / R, V / R]}})
    ref = ReferenceGenerator(sc, 2)
    for k in range(1, 400):
        nb = circle_pose(k - 1)
        ref.neighbour_pose(nb)
        r = ref.at(k * 0.01, True)
    head = circle_pose(399)  # the step-k-1 pose predicted one period: the step-k pose
    assert math.hypot(r.x, r.y - R) == pytest.approx(R, abs=1e-4)  # on the circle
    chord = math.hypot(r.x - head.x, r.y - head.y)
    assert chord == pytest.approx(2 * R * math.sin(delta / (2 * R)), abs=2e-4)  # delta of arc behind
    assert r.phi == pytest.approx(head.phi - delta / R, abs=2e-3)
    assert r.omega == pytest.approx(r.v / R, rel=1e-6)
    # the paper's reference (heading mode) is delta back along the head's tangent: off the
    # circle by sqrt(R^2 + delta^2) - R = 28 cm
    heading = ReferenceGenerator(from_dict({"robots": {"count": 2, "spacing": delta, "topology": "chain",
                                                       "follow": "heading", "coordination_start": 0.0}}), 2)
    heading.neighbour_pose(circle_pose(398))
    h = heading.at(3.99, True)
    assert math.hypot(h.x, h.y - R) == pytest.approx(math.hypot(R, delta), abs=1e-4)


@pytest.mark.parametrize("name", ["paper-platoon", "paper-platoon-unlimited", "spill-adaptive", "platoon-10"])
def test_straight_scenarios_are_unchanged(name):
    """robots.follow = auto is `heading` (the paper's reference) when the profile never turns:
    the truth is bit-for-bit that of the heading reference. And the path reference on the same
    straight runs stays within a millimetre of it."""
    sc = load_scenario(name)
    assert sc.robots.follow == "auto" and not sc.robots.follows_path(sc.profile)
    # past coordination start (3 s) and the first speed changes (where the unlimited slip)
    steps = 400 if name == "platoon-10" else 800
    auto = run_inprocess(sc, steps=steps).trace
    heading = run_inprocess(load_scenario(name, ['robots.follow="heading"']), steps=steps).trace
    for key in ("truth_pose", "tau_cmd", "slip_speed"):
        assert np.array_equal(auto[key], heading[key]), key
    if name == "paper-platoon-unlimited":
        assert auto["slipping"].any()
    if name == "paper-platoon":
        path = run_inprocess(load_scenario(name, ['robots.follow="path"']), steps=steps).trace
        assert np.abs(path["truth_pose"][:, :, :2] - heading["truth_pose"][:, :, :2]).max() < 1e-3


def test_curves_follow_the_path_by_default():
    sc = load_scenario("curve")
    assert sc.robots.follows_path(sc.profile)
    assert not load_scenario("curve", ['robots.follow="heading"']).robots.follows_path(sc.profile)
