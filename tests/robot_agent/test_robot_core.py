"""Robot software core: encoder, odometry, reference, Eq. 5/7/8/11, limiter, faults, and
the closed loop on an ideal rolling model (no world process needed)."""
from __future__ import annotations

import math

import msgspec
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from platoon_sim.protocol.wire import codec
from platoon_sim.protocol.wire.messages import Cmd, Pose, Sensors, Status
from platoon_sim.protocol.scenario.params import RobotParams
from platoon_sim.protocol.scenario.spec import Limiter as LimiterConfig
from platoon_sim.protocol.scenario.spec import from_dict
from platoon_sim.robot_agent.controller import (InnerLoop, OuterLoop, combine_torques, split_torques,
                                    tracking_error)
from platoon_sim.robot_agent.core import RobotCore
from platoon_sim.robot_agent.encoder import Encoder, counts_of
from platoon_sim.robot_agent.limiter import TorqueLimiter
from platoon_sim.robot_agent.odometry import Odometry, arc_step, wrap_angle
from platoon_sim.robot_agent.reference import (PiecewiseLinear, ReferenceGenerator, VelocityProfile,
                                   VirtualReference)
from platoon_sim.protocol.scenario.topology import neighbour_of

P = RobotParams()
CPR = P.encoder_cpr
K = 2 * math.pi / CPR  # rad per count
DT = 0.01


def scenario(**sections):
    return from_dict({k: v for k, v in sections.items()})


# ------------------------------------------------------------------ encoder

def test_encoder_counts_are_the_floor_of_the_angle():
    assert CPR == 1856
    assert counts_of(0.0, CPR) == 0
    assert counts_of(0.5 * K, CPR) == 0
    assert counts_of(1.5 * K, CPR) == 1
    assert counts_of(2 * math.pi + 0.5 * K, CPR) == CPR
    assert counts_of(-0.5 * K, CPR) == -1  # floor, not truncation
    assert counts_of(-1.5 * K, CPR) == -2
    assert counts_of(10.25 * 2 * math.pi, CPR) == math.floor(10.25 * CPR)


def test_frozen_encoder_holds_and_loses_the_counts_it_missed():
    enc = Encoder(CPR)
    assert enc.read(10.5 * K, 3.5 * K) == (10, 3)
    assert enc.read(20.5 * K, 8.5 * K, frozen=True) == (10, 3)
    assert enc.read(30.5 * K, 9.5 * K, frozen=True) == (10, 3)
    # resumes from the held value: the 20 and 6 counts turned while frozen are lost, no jump
    assert enc.read(31.5 * K, 9.5 * K) == (11, 3)
    assert enc.read(35.5 * K, 12.5 * K) == (15, 6)


# ------------------------------------------------------------------ odometry

def test_odometry_straight_line_from_equal_counts():
    odo = Odometry(P.r, P.b, K, start=(1.0, -2.0, 0.0), window=4)
    for k in range(101):
        state = odo.update(k * DT, 7 * k, 7 * k)
    assert state.x == pytest.approx(1.0 + 100 * 7 * K * P.r, abs=1e-12)
    assert state.y == pytest.approx(-2.0, abs=1e-12)
    assert state.phi == pytest.approx(0.0, abs=1e-15)
    assert state.v == pytest.approx(7 * K * P.r / DT, rel=1e-9)
    assert state.omega == pytest.approx(0.0, abs=1e-12)


def test_odometry_arc_matches_circle_geometry():
    dR, dL = 9, 5  # counts per step
    odo = Odometry(P.r, P.b, K, start=(0.0, 0.0, 0.0), window=4)
    n = 400
    for k in range(n + 1):
        state = odo.update(k * DT, dR * k, dL * k)
    radius = P.b * (dR + dL) / (dR - dL)
    phi = n * P.r * (dR - dL) * K / (2 * P.b)
    assert state.phi == pytest.approx(phi, rel=1e-12)
    assert state.x == pytest.approx(radius * math.sin(phi), abs=1e-9)
    assert state.y == pytest.approx(radius * (1 - math.cos(phi)), abs=1e-9)
    assert state.omega == pytest.approx(P.r * (dR - dL) * K / (2 * P.b * DT), rel=1e-9)


def test_odometry_from_quantised_true_circle_stays_within_counts():
    v, w = 0.3, 0.8  # true unicycle motion of the midpoint
    enc = Encoder(CPR)
    odo = Odometry(P.r, P.b, K, window=4)
    for k in range(501):
        t = k * DT
        th_r, th_l = (v + P.b * w) * t / P.r, (v - P.b * w) * t / P.r
        state = odo.update(t, *enc.read(th_r, th_l))
    radius, phi = v / w, w * 5.0
    assert state.phi == pytest.approx(phi, abs=2 * K * P.r / P.b)  # a count or two of heading
    assert math.hypot(state.x - radius * math.sin(phi), state.y - radius * (1 - math.cos(phi))) < 2e-3
    assert state.v == pytest.approx(v, abs=K * P.r / (4 * DT) + 1e-9)  # one count over the window


def test_wrap_angle_range():
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(-math.pi) == math.pi
    assert wrap_angle(3 * math.pi) == math.pi
    assert wrap_angle(2 * math.pi + 0.1) == pytest.approx(0.1)
    assert wrap_angle(-2 * math.pi - 0.1) == pytest.approx(-0.1)


# ------------------------------------------------------------------ limiter

def limiter(**cfg):
    return TorqueLimiter(P, LimiterConfig(**cfg))


def test_limit_is_safety_times_tau_max():
    assert limiter().limit() == pytest.approx(P.tau_max(0.24))
    assert limiter().limit() == pytest.approx(0.092, abs=5e-4)
    assert limiter(safety=0.8).limit() == pytest.approx(0.8 * P.tau_max(0.24))
    assert limiter(mu_nominal=0.192).limit() == pytest.approx(P.tau_max(0.192))
    assert limiter(adaptive=True).limit(mu_estimate=0.15) == pytest.approx(P.tau_max(0.15))
    assert limiter(adaptive=False).limit(mu_estimate=0.15) == pytest.approx(P.tau_max(0.24))


def test_per_wheel_limiter_clips_each_wheel_alone():
    lim = limiter()
    L = lim.limit()
    out = lim(0.2, -0.05)
    assert (out.tau_r, out.tau_l) == (pytest.approx(L), -0.05)
    assert (out.saturated_r, out.saturated_l) == (True, False)
    out = lim(-0.3, -0.1)
    assert (out.tau_r, out.tau_l) == (pytest.approx(-L), pytest.approx(-L))
    assert out.saturated_r and out.saturated_l


def test_curvature_limiter_keeps_the_ratio():
    lim = limiter(mode="curvature")
    L = lim.limit()
    out = lim(0.2, 0.06)
    assert out.tau_r == pytest.approx(L)
    assert out.tau_l == pytest.approx(L * 0.3)
    assert (out.saturated_r, out.saturated_l) == (True, False)
    out = lim(-0.3, 0.15)  # both over: the larger meets the limit, the ratio stays -2
    assert (out.tau_r, out.tau_l) == (pytest.approx(-L), pytest.approx(L / 2))
    assert out.saturated_r and out.saturated_l
    out = lim(0.05, -0.03)  # below the limit: untouched
    assert (out.tau_r, out.tau_l) == (0.05, -0.03)
    assert not (out.saturated_r or out.saturated_l)


def test_disabled_limiter_passes_through():
    out = limiter(enabled=False)(0.13, -0.12)
    assert (out.tau_r, out.tau_l) == (0.13, -0.12)
    assert not (out.saturated_r or out.saturated_l)


torques = st.floats(-0.5, 0.5, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(torques, torques, st.sampled_from(["per_wheel", "curvature"]), st.floats(0.3, 1.5))
def test_limited_torque_never_exceeds_the_limit(tr, tl, mode, safety):
    lim = limiter(mode=mode, safety=safety)
    out = lim(tr, tl)
    assert abs(out.tau_r) <= out.limit and abs(out.tau_l) <= out.limit
    assert out.saturated_r == (abs(tr) > out.limit) and out.saturated_l == (abs(tl) > out.limit)
    if mode == "curvature" and tl != 0 and out.tau_l != 0:
        assert out.tau_r / out.tau_l == pytest.approx(tr / tl, rel=1e-9)
    if abs(tr) <= out.limit and abs(tl) <= out.limit:
        assert (out.tau_r, out.tau_l) == (tr, tl)


# ------------------------------------------------------------------ Eq. 5, 7, 11

def test_tracking_error_by_hand():
    phi = math.radians(30)
    x_e, y_e, phi_e = tracking_error((1.0, 2.0, 0.9), (0.5, 1.0, phi))
    # rotate (0.5, 1.0) by -30 degrees
    assert x_e == pytest.approx(0.5 * math.cos(phi) + 1.0 * math.sin(phi))
    assert y_e == pytest.approx(-0.5 * math.sin(phi) + 1.0 * math.cos(phi))
    assert phi_e == pytest.approx(0.9 - phi)
    # heading error across the +-pi seam is the short way round
    _, _, phi_e = tracking_error((0.0, 0.0, 3.1), (0.0, 0.0, -3.1))
    assert phi_e == pytest.approx(6.2 - 2 * math.pi)


def test_outer_loop_eq7():
    outer = OuterLoop(k_x=4.0, k_y=16.0, k_phi=6.0)
    v_d, w_d = outer(0.01, -0.02, 0.1, v_r=0.3, w_r=0.2)
    assert v_d == pytest.approx(0.3 * math.cos(0.1) + 4.0 * 0.01)
    assert w_d == pytest.approx(0.2 + 0.3 * (16.0 * -0.02 + 6.0 * math.sin(0.1)))


def test_eq11_split_and_inverse():
    tau_r, tau_l = split_torques(2.0, 0.1, P.r, P.b)
    assert tau_r == pytest.approx(P.r / 2 * (2.0 + 0.1 / P.b))
    assert tau_l == pytest.approx(P.r / 2 * (2.0 - 0.1 / P.b))
    F, tau_w = combine_torques(tau_r, tau_l, P.r, P.b)
    assert (F, tau_w) == (pytest.approx(2.0), pytest.approx(0.1))


# ------------------------------------------------------------------ reference

def test_piecewise_linear_integral_is_the_area():
    f = PiecewiseLinear([0.0, 1.0, 4.0, 5.0], [0.0, 0.3, 0.3, 0.0])
    assert f(0.5) == pytest.approx(0.15)
    assert f(-1.0) == 0.0 and f(9.0) == 0.0
    assert f.integral(0.0, 0.5) == pytest.approx(0.15 * 0.5 ** 2)
    assert f.integral(0.0, 5.0) == pytest.approx(0.15 + 0.9 + 0.15)
    assert f.integral(0.0, 12.0) == pytest.approx(1.2)  # held at zero after the end


def test_virtual_reference_distance_is_area_under_v():
    prof = VelocityProfile([0.0, 0.5, 3.5, 4.0, 6.5, 7.0, 9.0], [0.0, 0.45, 0.45, 0.15, 0.15, 0.5, 0.0])
    ref = VirtualReference(prof, (1.0, 2.0, math.pi / 2))
    for t in (0.25, 0.5, 2.0, 3.75, 6.8, 9.0, 11.0):
        x, y, phi = ref.pose_at(t)
        assert x == pytest.approx(1.0, abs=1e-12)
        assert y - 2.0 == pytest.approx(prof.v.integral(0.0, t), abs=1e-12)
        assert phi == pytest.approx(math.pi / 2)
    area = 0.5 * 0.45 * 0.5 + 0.45 * 3.0 + 0.5 * (0.45 + 0.15) * 0.5 + 0.15 * 2.5 + 0.5 * (0.15 + 0.5) * 0.5 + 0.5 * 0.5 * 2
    assert ref.pose_at(20.0)[1] - 2.0 == pytest.approx(area)


def test_virtual_reference_constant_turn_is_a_circle():
    ref = VirtualReference(VelocityProfile([0.0, 10.0], [0.3, 0.3], [0.5, 0.5]), (0.0, 0.0, 0.0))
    for t in (0.37, 1.0, 4.0, 9.5):
        x, y, phi = ref.pose_at(t)
        assert phi == pytest.approx(0.5 * t)
        assert x == pytest.approx(0.6 * math.sin(0.5 * t), abs=1e-9)
        assert y == pytest.approx(0.6 * (1 - math.cos(0.5 * t)), abs=1e-9)


def test_neighbour_ids():
    assert [neighbour_of("ring", 3, i) for i in (1, 2, 3)] == [3, 1, 2]
    assert [neighbour_of("chain", 3, i) for i in (1, 2, 3)] == [None, 1, 2]
    assert neighbour_of("ring", 1, 1) is None and neighbour_of("chain", 1, 1) is None
    assert neighbour_of("ring", 2, 1) == 2
    sc = scenario(robots={"count": 4, "topology": "ring"})
    assert [RobotCore(sc, i).neighbour_id for i in (1, 2, 3, 4)] == [4, 1, 2, 3]
    with pytest.raises(ValueError):
        RobotCore(sc, 5)


def ring(coordination_start=0.0, **extra):
    return scenario(robots={"count": 3, "topology": "ring", "spacing": 0.6, "coordination_start": coordination_start},
                    profile={"t": [0.0, 100.0], "v": [0.2, 0.2]}, **extra)


def nb_pose(step, x, y, phi, v=0.0, omega=0.0):
    return Pose(step=step, t=step * DT, x=x, y=y, phi=phi, v=v, omega=omega)


def test_follower_tracks_predecessor_moved_back_along_its_heading():
    gen = ReferenceGenerator(ring(), 2, predict_neighbour=False)
    gen.neighbour_pose(nb_pose(4, 1.0, 2.0, 0.5))
    ref = gen.at(5 * DT, fresh=True)
    assert (ref.x, ref.y) == (pytest.approx(1.0 - 0.6 * math.cos(0.5)), pytest.approx(2.0 - 0.6 * math.sin(0.5)))
    assert ref.phi == pytest.approx(0.5)
    assert (ref.v, ref.omega) == (pytest.approx(0.2), 0.0)  # feed-forward is the profile's


def test_ring_leader_tracks_the_tail_moved_ahead():
    gen = ReferenceGenerator(ring(), 1, predict_neighbour=False)
    assert gen.neighbour_id == 3
    gen.neighbour_pose(nb_pose(4, -1.2, 0.1, -0.2))
    ref = gen.at(5 * DT, fresh=True)
    assert ref.x == pytest.approx(-1.2 + 2 * 0.6 * math.cos(-0.2))
    assert ref.y == pytest.approx(0.1 + 2 * 0.6 * math.sin(-0.2))
    assert ref.phi == pytest.approx(-0.2)


def test_neighbour_pose_predicted_one_step_with_its_velocity():
    gen = ReferenceGenerator(ring(), 2)
    gen.neighbour_pose(nb_pose(4, 1.0, 0.0, 0.0, v=0.5, omega=1.0))
    ref = gen.at(5 * DT, fresh=True)
    x, y, phi = arc_step(1.0, 0.0, 0.0, 0.5 * DT, 1.0 * DT)
    assert ref.x == pytest.approx(x - 0.6 * math.cos(phi))
    assert ref.y == pytest.approx(y - 0.6 * math.sin(phi))
    assert ref.phi == pytest.approx(0.01)


def test_before_coordination_each_robot_tracks_its_own_copy():
    sc = ring(coordination_start=3.0)
    for rid in (1, 2, 3):
        gen = ReferenceGenerator(sc, rid)
        gen.neighbour_pose(nb_pose(99, 50.0, 50.0, 1.0))
        ref = gen.at(1.0, fresh=True)
        x0, y0, _ = sc.robots.start_poses()[rid - 1]
        assert ref.source == "virtual"
        assert (ref.x, ref.y) == (pytest.approx(x0 + 0.2), pytest.approx(y0))
        assert gen.at(3.0, fresh=True).source == "neighbour"


def test_lost_neighbour_is_propagated_with_the_feed_forward():
    gen = ReferenceGenerator(ring(), 2, predict_neighbour=True)
    gen.neighbour_pose(nb_pose(10, 1.0, 0.0, 0.0, v=0.7))
    gen.at(11 * DT, fresh=True)
    for k in range(12, 60):
        gen.neighbour_pose(None)
        ref = gen.at(k * DT, fresh=False)
    assert ref.source == "extrapolated"
    # last pose at t = 0.10 moved by the profile's 0.2 m/s (not its own 0.7) to t = 0.59
    assert ref.x == pytest.approx(1.0 + 0.2 * (0.59 - 0.10) - 0.6, abs=1e-9)
    assert ref.y == pytest.approx(0.0, abs=1e-12)
    # a fresh pose takes over again
    gen.neighbour_pose(nb_pose(59, 2.0, 0.0, 0.0))
    assert gen.at(60 * DT, fresh=True).x == pytest.approx(1.4)


def test_lost_before_any_pose_keeps_the_virtual_reference():
    gen = ReferenceGenerator(ring(), 3)
    ref = gen.at(0.5, fresh=False)
    assert ref.source == "virtual"
    assert ref.x == pytest.approx(-1.2 + 0.1)


def test_chain_leader_and_single_robot_never_listen():
    for sc, rid in ((scenario(robots={"count": 3, "topology": "chain"}), 1),
                    (scenario(robots={"count": 1}), 1)):
        core = RobotCore(sc, rid)
        assert core.neighbour_id is None
        assert not core.needs_neighbour(5)


# ------------------------------------------------------------------ RobotCore

def sensors(k, th_r=0.0, th_l=0.0):
    return Sensors(step=k, t=k * DT, wheel_angle_r=th_r, wheel_angle_l=th_l)


def test_open_loop_schedule_through_the_limiter():
    for enabled, expect in ((False, 0.13), (True, P.tau_max(0.24))):
        sc = scenario(robots={"count": 1}, control={"mode": "open_loop",
                                                     "open_loop": {"torque": 0.13, "duration": 0.5}},
                      limiter={"enabled": enabled})
        core = RobotCore(sc, 1)
        outs = [core.step(sensors(k), None) for k in range(80)]
        for k, o in enumerate(outs):
            want = expect if k * DT < 0.5 else 0.0
            assert (o.cmd.tau_r, o.cmd.tau_l) == (pytest.approx(want), pytest.approx(want)), k
            assert o.status.tau_r_raw == pytest.approx(0.13 if k * DT < 0.5 else 0.0)
            assert o.status.saturated_r == (enabled and k * DT < 0.5)


def test_step_output_is_valid_wire_messages():
    core = RobotCore(ring(), 2)
    core.step(sensors(0), None)
    out = core.step(sensors(1, 3 * K, 2 * K), nb_pose(0, 0.0, 0.0, 0.0))
    for msg, kind in ((out.cmd, Cmd), (out.pose, Pose), (out.status, Status)):
        assert codec.decode(codec.encode(msg), kind) == msg
    assert out.cmd.step == out.pose.step == out.status.step == 1
    assert out.status.encoder_r == 3 and out.status.encoder_l == 2
    assert out.status.mu_estimate == pytest.approx(0.24)
    assert not out.status.neighbour_lost
    names = set(msgspec.structs.asdict(out.status))
    assert {"x_ref", "y_ref", "phi_ref", "neighbour_lost", "tau_limit"} <= names


def test_needs_neighbour_and_comm_loss():
    sc = ring(faults=[{"kind": "comm_loss", "robot": 2, "t": 0.5, "duration": 0.3}])
    core = RobotCore(sc, 2)
    assert not core.needs_neighbour(0)
    assert core.needs_neighbour(1) and core.needs_neighbour(49)
    assert not core.needs_neighbour(50) and not core.needs_neighbour(79)
    assert core.needs_neighbour(80)
    assert RobotCore(sc, 3).needs_neighbour(60)  # the fault is robot 2's
    lost = []
    for k in range(100):
        out = core.step(sensors(k), nb_pose(k - 1, 0.6, 0.0, 0.0) if k >= 1 else None)
        lost.append(out.status.neighbour_lost)
        if 50 <= k < 80:
            assert out.reference.source == "extrapolated"  # the pose given is ignored
    assert lost[1:50] == [False] * 49 and all(lost[50:80]) and not any(lost[80:])


def test_freeze_encoder_fault_stops_the_counts():
    sc = scenario(robots={"count": 1}, faults=[{"kind": "freeze_encoder", "robot": 1, "t": 0.2, "duration": 0.1}])
    core = RobotCore(sc, 1)
    counts = [core.step(sensors(k, k * 5.5 * K, k * 5.5 * K), None).status.encoder_r for k in range(40)]
    assert counts[19] == math.floor(19 * 5.5)
    assert len(set(counts[20:30])) == 1 and counts[20] == counts[19]
    assert counts[31] - counts[30] in (5, 6)  # counting again, from where it stopped
    assert counts[39] < math.floor(39 * 5.5)


# ------------------------------------------------------------------ anti-windup

def test_conditional_integration_rule():
    inner = InnerLoop(P.m_eff, P.I_eff, 8.0, 20.0, 0.4, 1.0, P.r, P.b)
    inner.integrate(0.1, 0.2, DT, sat_r=+1, sat_l=0)  # both would push the right wheel up further
    assert (inner.int_v, inner.int_w) == (0.0, 0.0)
    inner.integrate(-0.1, -0.2, DT, sat_r=+1, sat_l=0)  # both unwind it
    assert (inner.int_v, inner.int_w) == (pytest.approx(-0.001), pytest.approx(-0.002))
    inner.integrate(0.0, 0.2, DT, sat_r=0, sat_l=+1)  # +w_e lowers the left torque: fine
    assert inner.int_w == pytest.approx(0.0)
    inner.integrate(0.1, 0.0, DT, sat_r=0, sat_l=-1)  # +v_e raises a wheel cut at its lower limit
    assert inner.int_v == pytest.approx(0.0)


def test_integrator_frozen_while_saturated():
    """A robot whose wheels do not turn: the speed error persists, the torque saturates,
    and from then on the integral stops growing (without the limiter it keeps growing)."""
    results = {}
    for enabled in (True, False):
        sc = scenario(robots={"count": 1}, profile={"t": [0.0, 10.0], "v": [0.3, 0.3]},
                      limiter={"enabled": enabled})
        core = RobotCore(sc, 1)
        ints, sat = [], []
        for k in range(300):
            out = core.step(sensors(k), None)
            ints.append(core.controller.inner.int_v)
            sat.append(out.status.saturated_r)
            assert abs(out.cmd.tau_r) <= (out.status.tau_limit if enabled else P.motor_peak_torque) + 1e-12
        results[enabled] = ints, sat
    ints, sat = results[True]
    first = sat.index(True)
    assert 0 < first < 200 and all(sat[first:])
    assert max(ints[first:]) == pytest.approx(ints[first], abs=1e-12)
    free, _ = results[False]
    assert free[-1] > 2 * ints[-1] > 0


# ------------------------------------------------------------------ closed loop, ideal rolling model

class RollingRobot:
    """Unicycle that rolls without slip: m_eff v' = F, I_eff w' = tau_w from Eq. 11's inverse,
    true wheel angles from v = r (wR + wL) / 2, w = r (wR - wL) / (2 b)."""

    def __init__(self, pose, sub=10):
        self.x, self.y, self.phi = pose
        self.v = self.w = self.th_r = self.th_l = 0.0
        self.sub = sub

    def advance(self, tau_r, tau_l, dt=DT):
        F, tau_w = combine_torques(tau_r, tau_l, P.r, P.b)
        h = dt / self.sub
        for _ in range(self.sub):
            self.th_r += h * (self.v + P.b * self.w) / P.r
            self.th_l += h * (self.v - P.b * self.w) / P.r
            self.x, self.y, self.phi = arc_step(self.x, self.y, self.phi, h * self.v, h * self.w)
            self.v += h * F / P.m_eff
            self.w += h * tau_w / P.I_eff


def closed_loop(profile, offset, limiter_on, T=8.0):
    sc = scenario(robots={"count": 1, "start": [[0.0, 0.0, 0.0]]}, profile=profile,
                  limiter={"enabled": limiter_on})
    core = RobotCore(sc, 1, initial_pose=offset)  # the robot starts off its reference
    robot = RollingRobot(offset)
    V, outs, truth = [], [], []
    for k in range(int(T / DT)):
        out = core.step(sensors(k, robot.th_r, robot.th_l), None)
        s = out.status
        V.append(0.5 * (s.x_e ** 2 + s.y_e ** 2) + (1 - math.cos(s.phi_e)) / sc.control.track.k_y)
        outs.append(out)
        truth.append((robot.x, robot.y))
        robot.advance(out.cmd.tau_r, out.cmd.tau_l)
    return V, outs, truth


def window_max(V, n=100):
    return [max(V[i:i + n]) for i in range(0, len(V), n)]


STRAIGHT = {"t": [0.0, 100.0], "v": [0.3, 0.3]}
CURVED = {"t": [0.0, 100.0], "v": [0.3, 0.3], "omega": [0.5, 0.5]}


@pytest.mark.parametrize("profile", [STRAIGHT, CURVED], ids=["straight", "curved"])
def test_closed_loop_tracks_with_lyapunov_decreasing(profile):
    V, outs, truth = closed_loop(profile, (-0.05, 0.04, 0.15), limiter_on=False)
    peaks = window_max(V)
    assert peaks[0] > 1e-3
    for a, b in zip(peaks, peaks[1:]):
        assert b <= a or b < 1e-7, peaks  # decreasing until quantisation noise
    assert max(V[-100:]) < min(1e-6, 1e-3 * peaks[0])  # errors down to a count or so
    s = outs[-1].status
    assert abs(s.x_e) < 1e-3 and abs(s.y_e) < 1e-3 and abs(s.phi_e) < 5e-3
    # and the encoder pose is the true pose up to quantisation (no slip in this model)
    assert max(math.hypot(o.pose.x - x, o.pose.y - y) for o, (x, y) in zip(outs, truth)) < 5e-4


@pytest.mark.parametrize("profile", [STRAIGHT, CURVED], ids=["straight", "curved"])
def test_closed_loop_with_limiter_never_exceeds_it(profile):
    V, outs, _ = closed_loop(profile, (-0.3, 0.1, 0.3), limiter_on=True)
    limit = P.tau_max(0.24)
    assert max(max(abs(o.status.tau_r_raw), abs(o.status.tau_l_raw)) for o in outs) > 1.2 * limit
    assert max(max(abs(o.cmd.tau_r), abs(o.cmd.tau_l)) for o in outs) <= limit + 1e-12
    assert any(o.status.saturated_r or o.status.saturated_l for o in outs)
    assert max(V[-100:]) < 1e-4 * max(V)  # still converges, through saturation


def test_ring_platoon_on_rolling_robots_keeps_spacing_and_speed():
    sc = scenario(robots={"count": 3, "topology": "ring", "spacing": 0.6096, "coordination_start": 1.0,
                          "start": [[0.6096, 0.0, 0.0], [0.0, 0.0, 0.0], [-0.6096, 0.0, 0.0]]},
                  profile={"t": [0.0, 0.5, 4.0, 4.5, 8.0], "v": [0.0, 0.4, 0.4, 0.0, 0.0]})
    cores = [RobotCore(sc, i) for i in (1, 2, 3)]
    robots = [RollingRobot(p) for p in sc.robots.start_poses()]
    poses = [None] * 3
    for k in range(800):
        new = []
        for core, robot in zip(cores, robots):
            nb = poses[core.neighbour_id - 1] if core.needs_neighbour(k) else None
            out = core.step(sensors(k, robot.th_r, robot.th_l), nb)
            new.append(out.pose)
            robot.advance(out.cmd.tau_r, out.cmd.tau_l)
            if k > 100:
                assert out.reference.source == "neighbour"
        poses = new
    distance = VelocityProfile([0.0, 0.5, 4.0, 4.5, 8.0], [0.0, 0.4, 0.4, 0.0, 0.0]).v.integral(0.0, 8.0)
    assert robots[0].x == pytest.approx(0.6096 + distance, abs=0.01)  # the ring does not fall behind
    for a, b in zip(robots, robots[1:]):
        assert a.x - b.x == pytest.approx(0.6096, abs=0.005)


def test_reference_jump_is_not_differentiated_into_feed_forward():
    """A neighbour pose that returns 5 cm away from where it was extrapolated to is a step
    in x_e; the feed-forward acceleration must not spike (it is skipped on the source change)."""
    core = RobotCore(ring(), 2)
    robot = RollingRobot((-0.6, 0.0, 0.0))
    lead_x = 0.0
    for k in range(200):
        lead_x += 0.2 * DT
        if 100 <= k < 150:
            nb = None  # lost: extrapolated with the profile's 0.2 m/s
        else:
            nb = nb_pose(k - 1, lead_x + (0.05 if k >= 150 else 0.0), 0.0, 0.0, v=0.2)
        out = core.step(sensors(k, robot.th_r, robot.th_l), nb)
        robot.advance(out.cmd.tau_r, out.cmd.tau_l)
        if k == 150:
            assert out.reference.source == "neighbour"
            assert out.status.x_e > 0.03  # the jump is there
            assert abs(core.controller.inner.a_v) < 0.5  # but not in the feed-forward
    assert abs(out.status.x_e) < 0.02  # and the feedback takes it up


def test_adaptive_limit_only_lowers_mu_unless_asked():
    from platoon_sim.protocol.scenario.params import RobotParams
    from platoon_sim.protocol.scenario.spec import Limiter
    from platoon_sim.robot_agent.limiter import TorqueLimiter

    p = RobotParams()
    lim = TorqueLimiter(p, Limiter(adaptive=True, mu_nominal=0.24))
    assert lim.limit(0.12) == pytest.approx(p.tau_max(0.12))
    assert lim.limit(0.40) == pytest.approx(p.tau_max(0.24))
    up = TorqueLimiter(p, Limiter(adaptive=True, mu_nominal=0.24, adaptive_above_nominal=True))
    assert up.limit(0.40) == pytest.approx(p.tau_max(0.40))
