"""The friction-circle limiter against the friction-circle geometry and the world's Coulomb
contact: Eq. 4 on a straight line, |(F_long, F_lat)| <= safety mu N on every wheel in a
turn, and the steady-turn speed limit where the world's wheels start to slide."""
from __future__ import annotations

import math

import numpy as np
import pytest

from platoon_sim.coordinator.inprocess import run_inprocess
from platoon_sim.coordinator.scenarios import load_scenario
from platoon_sim.protocol.scenario.params import RobotParams
from platoon_sim.protocol.scenario.spec import Limiter as LimiterConfig
from platoon_sim.protocol.scenario.spec import from_dict
from platoon_sim.robot_agent.limiter import Motion, TorqueLimiter, speed_scale, turn_forces
from platoon_sim.robot_agent.reference import ProfileClock, VelocityProfile, VirtualReference
from platoon_sim.world import WorldCore

P = RobotParams()
N = P.normal_load
MU = 0.24


def circle(**cfg) -> TorqueLimiter:
    return TorqueLimiter(P, LimiterConfig(mode="friction_circle", **cfg))


def rolling_forces(tau_r: float, tau_l: float, v: float, w: float) -> tuple[float, float]:
    """Longitudinal ground forces of a rolling robot, from docs/model.md section 3 (not the limiter's code):
    m_eff dv = (tau_R + tau_L)/r + m_t d w^2, I_eff dw = b (tau_R - tau_L)/r - m_t d w v,
    I_wy alpha_i = tau_i - r F_i, alpha_i = (dv +- b dw)/r."""
    dv = ((tau_r + tau_l) / P.r + P.m_t * P.d * w * w) / P.m_eff
    dw = (P.b * (tau_r - tau_l) / P.r - P.m_t * P.d * w * v) / P.I_eff
    f_r = (tau_r - P.I_wy * (dv + P.b * dw) / P.r) / P.r
    f_l = (tau_l - P.I_wy * (dv - P.b * dw) / P.r) / P.r
    return f_r, f_l


def test_straight_line_is_eq4():
    """No turn: no lateral force, the limit is safety * tau_max (Eq. 4) and equal torques over it
    get exactly that, as the per-wheel limiter would give them."""
    for safety in (1.0, 0.8):
        lim = circle(safety=safety)
        still = Motion(0.4, 0.0, 0.0, 0.4, 0.0)
        out = lim(0.13, 0.13, motion=still)
        assert out.limit == pytest.approx(safety * P.tau_max(MU), rel=1e-12)
        assert out.tau_r == pytest.approx(safety * P.tau_max(MU), rel=1e-12) == out.tau_l
        assert out.saturated_r and out.saturated_l
        f_r, f_l = rolling_forces(out.tau_r, out.tau_l, 0.4, 0.0)
        assert f_r == pytest.approx(safety * MU * N, rel=1e-12)  # Eq. 2 force at Eq. 4 torque
        small = lim(0.05, -0.03, motion=still)
        assert (small.tau_r, small.tau_l) == (0.05, -0.03) and not (small.saturated_r or small.saturated_l)


HORIZON = 0.03  # the robot's: odometry lag (half a 4-step window) plus the period, at 10 ms


def yaw_acceleration(tau_r: float, tau_l: float, v: float, w: float) -> float:
    """The rolling ODE's dw (docs/model.md section 3), independent of the limiter's code."""
    return (P.b * (tau_r - tau_l) / P.r - P.m_t * P.d * w * v) / P.I_eff


def applied_share(v, w, dw, vm, wm, tau_r, tau_l) -> tuple[float, float]:
    """(q, omega one horizon ahead) of the torques that are applied: q = m_t |v w + d dw| / 2 of
    the commanded motion, or of the measured one with these torques' yaw acceleration, at
    the odometry's omega and one horizon ahead, whichever is largest."""
    dw_a = yaw_acceleration(tau_r, tau_l, vm, wm)
    w_ahead = wm + HORIZON * dw_a
    q = 0.5 * P.m_t * max(abs(v * w + P.d * dw), abs(vm * wm + P.d * dw_a), abs(vm * w_ahead + P.d * dw_a))
    return q, w_ahead


def test_every_wheel_stays_inside_its_friction_circle():
    """Random turns and demands: the forces that occur, those of the applied torques, satisfy
    F_i^2 + q^2 <= (safety mu N)^2 on both wheels, at the odometry's omega and one horizon
    ahead of it, with q the lateral share of the applied torques' own yaw acceleration; the
    limit is the largest that does (a cut wheel sits on its circle, to the bisection's
    resolution), and a wheel that was not cut keeps its torque."""
    rng = np.random.default_rng(7)
    cut_seen = 0
    for _ in range(400):
        safety = rng.choice([1.0, 0.8])
        lim = TorqueLimiter(P, LimiterConfig(mode="friction_circle", safety=safety), horizon=HORIZON)
        v, w, dw = rng.uniform(-0.9, 0.9), rng.uniform(-2.0, 2.0), rng.uniform(-4.0, 4.0)
        vm, wm = v + rng.normal(0, 0.05), w + rng.normal(0, 0.1)
        radius = safety * MU * N
        demand = rng.uniform(-0.13, 0.13, 2)
        out = lim(*demand, motion=Motion(v, w, dw, vm, wm))
        q, w_ahead = applied_share(v, w, dw, vm, wm, out.tau_r, out.tau_l)
        if q >= radius:  # not even zero longitudinal force fits: nothing to check
            continue
        ends = (rolling_forces(out.tau_r, out.tau_l, vm, wm), rolling_forces(out.tau_r, out.tau_l, vm, w_ahead))
        for i, (tau, d, cut) in enumerate(zip((out.tau_r, out.tau_l), demand, (out.saturated_r, out.saturated_l))):
            worst = max(abs(end[i]) for end in ends)
            assert worst * worst + q * q <= radius * radius * (1 + 1e-9)
            if cut:
                cut_seen += 1
                assert math.hypot(worst, q) == pytest.approx(radius, rel=2e-3)
                assert out.limit * P.traction_per_torque == pytest.approx(worst, rel=5e-3, abs=1e-3)
            else:
                assert tau == d
    assert cut_seen > 50


def test_a_hard_turn_in_keeps_the_force_difference_that_turns():
    """A turn-in whose demanded torques' yaw acceleration alone would fill the circle: judged on
    the demand the bound would be 0 and the wheels could make no yaw moment. Judged on the
    applied torques the robot keeps turning, as hard as the circle allows, whatever the
    excess of the demand."""
    lim = TorqueLimiter(P, LimiterConfig(mode="friction_circle", safety=0.97), horizon=HORIZON)
    motion = Motion(0.8, 1.0, 3.0, 0.8, 0.9)
    radius = 0.97 * MU * N
    outs = [lim(d, -d, motion=motion) for d in (0.08, 0.1)]
    for out, d in zip(outs, (0.08, 0.1)):
        assert applied_share(*motion.__dict__.values(), d, -d)[0] >= radius  # the demand's share fills it
        assert out.limit > 0.5 * radius / P.traction_per_torque
        assert yaw_acceleration(out.tau_r, out.tau_l, 0.8, 0.9) > 4.0  # the commanded turn needs 3
    assert outs[0].tau_r - outs[0].tau_l == pytest.approx(outs[1].tau_r - outs[1].tau_l, rel=2e-3)


def test_turn_too_tight_for_the_circle_leaves_no_longitudinal_force():
    lim = circle()
    v, w = 0.9, 3.0  # q = m_t v w / 2 = 2.2 N > mu N = 1.21 N
    out = lim(0.1, 0.05, motion=Motion(v, w, 0.0, v, w))
    assert out.limit == 0.0
    assert rolling_forces(out.tau_r, out.tau_l, v, w) == pytest.approx((0.0, 0.0), abs=1e-12)
    # the command's governor slows such a turn until its steady forces fit
    g = lim.speed_scale(v, w)
    assert 0 < g < 1
    f_r, f_l, q = turn_forces(P, g * v, g * w)
    assert max(math.hypot(f_r, q / 2), math.hypot(f_l, q / 2)) == pytest.approx(0.8 * MU * N, rel=1e-9)
    assert circle(enabled=False).speed_scale(v, w) == 1.0
    assert TorqueLimiter(P, LimiterConfig()).speed_scale(v, w) == 1.0  # per_wheel does not govern


def world_in_steady_turn(v: float, w: float, mu: float = MU) -> WorldCore:
    sc = from_dict({"surface": {"mu_s": mu, "mu_k": mu, "variation": 0.0, "wheel_grip_spread": 0.0},
                    "motor": {"model": "ideal"}})
    core = WorldCore(sc.params, sc, np.zeros((1, 3)))
    core.set_velocity(forward=v, lateral=P.d * w, omega=w)  # rolling: axle midpoint has no side speed
    return core


@pytest.mark.parametrize("v, w", [(0.6, 1.2), (0.3, -2.0), (0.8, 1.6)])
def test_turn_forces_are_what_the_world_needs(v, w):
    """The steady turn's ground forces (turn_forces) with the torques that hold it
    (tau_i = r F_i: the wheels' spin does not change) are what the world's contact solver
    applies, and the robot keeps rolling."""
    f_r, f_l, q = turn_forces(P, v, w)
    core = world_in_steady_turn(v, w, mu=1.0)  # plenty of grip: the wheels must stick
    for _ in range(5):  # the first substep sees the torques only; the turn's rotation from the second
        core.substep(np.array([[P.r * f_r, P.r * f_l]]))
        c = core.contact
        assert not c["sliding"].any()
    # to the semi-implicit integration's O(omega dt) = 0.2 %
    assert c["force_long"][:, 0] == pytest.approx([f_r, f_l], rel=5e-3, abs=1e-3)
    assert c["force_lat"][:, 0].sum() == pytest.approx(q, rel=5e-3)


@pytest.mark.parametrize("radius_of_path", [0.5, 1.0])
def test_steady_turn_speed_limit_against_the_world(radius_of_path):
    """speed_scale at turn_share 1 gives the fastest steady turn whose per-wheel forces fit in
    mu N with the lateral force shared equally. The world (Coulomb, lateral force shared by
    remaining capacity) holds that turn, and slides once the summed capacity
    sum_i sqrt((mu N)^2 - F_i^2) no longer covers Q."""
    kappa = 1.0 / radius_of_path
    v0 = 2.0
    g = speed_scale(P, MU * N, v0, kappa * v0)
    v_max = g * v0

    def world_capacity_margin(v: float) -> float:
        f_r, f_l, q = turn_forces(P, v, kappa * v)
        R = MU * N
        return math.sqrt(max(R * R - f_r * f_r, 0)) + math.sqrt(max(R * R - f_l * f_l, 0)) - abs(q)

    assert world_capacity_margin(v_max) >= 0  # equal sharing is the conservative side
    lo, hi = v_max, 3.0  # the speed where the world's capacity runs out
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if world_capacity_margin(mid) > 0 else (lo, mid)
    v_world = lo
    for v, slides in ((0.98 * v_max, False), (1.03 * v_world, True)):
        core = world_in_steady_turn(v, kappa * v)
        f_r, f_l, _ = turn_forces(P, v, kappa * v)
        core.step(np.array([[P.r * f_r, P.r * f_l]]))  # a control period, 10 substeps
        assert core.wheels["slipping"].any() == slides, (v, v_max, v_world)


def test_profile_clock_slows_the_reference_along_the_same_path():
    prof = VelocityProfile([0.0, 1.0, 5.0], [0.5, 0.5, 0.5], [0.0, 1.0, 1.0])
    clock = ProfileClock(prof, lambda v, w: 0.5 if w > 0.5 else 1.0)
    dt = 0.01
    taus = [clock.at(k * dt)[0] for k in range(401)]
    assert np.all(np.diff(taus) > 0)
    # full speed until omega passes 0.5 (profile time 0.5 s), half speed after (within a step)
    assert taus[50] == pytest.approx(0.5, abs=1e-9)
    assert taus[100] == pytest.approx(0.5 + 0.5 * 0.5, abs=dt)
    assert taus[400] == pytest.approx(0.5 + 0.5 * 3.5, abs=dt)


def test_curve_in_process_governed_reference_stays_on_the_planned_path():
    """On `curve` with the friction circle the leader's reference is slowed where the arcs would
    not fit (a notice says so), but every reference point is still on the profile's path."""
    sc = load_scenario("curve", ['limiter.mode="friction_circle"'])
    res = run_inprocess(sc, steps=800)  # the first arc, until the tail has left it
    kinds = [(rid, kind) for _, kind, rid, _ in res.events]
    assert (1, "speed_lowered") in kinds and (1, "speed_restored") in kinds
    assert res.summary.events["speed_lowered"] >= 3
    prof = VelocityProfile.from_scenario(sc)
    start = sc.robots.start_poses()[0]
    virtual = VirtualReference(prof, start)
    path = np.array([virtual.pose_at(t) for t in np.arange(0.0, 8.0, 0.002)])[:, :2]
    leader = res.robots[0]
    ref = leader.last.reference
    assert ref.source == "virtual"
    # the reference at t = 8 s is behind the ungoverned one, and on the path
    free = np.array(prof.advance(start, 0.0, 8.0)[:2])
    assert np.hypot(*(free - (ref.x, ref.y))) > 0.05
    assert np.min(np.hypot(path[:, 0] - ref.x, path[:, 1] - ref.y)) < 1e-3
    assert not res.trace["slipping"].any()
