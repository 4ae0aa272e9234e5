"""World physics against closed-form results (rolling, sliding, re-sticking, yaw, motor).

Every expected value is computed from a formula of the model (docs/model.md), never from
stored simulator output.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from platoon_sim.protocol.scenario.params import RobotParams
from platoon_sim.protocol.scenario.spec import from_dict
from platoon_sim.world import WorldCore
from platoon_sim.world.motor import Motor, envelope_torque

P = RobotParams()
N0 = P.normal_load
DT = 0.001
DT_CTRL = 0.01


def make_core(n: int = 1, mu_s: float = 0.24, mu_k: float | None = None, motor: str = "ideal",
              variation: float = 0.0, poses=None, load_transfer: bool = False, grip_spread: float = 0.0,
              **sim) -> WorldCore:
    """A core on a uniform floor (no texture, identical tyres) by default."""
    data = {
        "surface": {"mu_s": mu_s, "mu_k": mu_s if mu_k is None else mu_k, "variation": variation,
                    "wheel_grip_spread": grip_spread},
        "motor": {"model": motor},
        "world": {"load_transfer": load_transfer},
        "sim": sim,
    }
    scenario = from_dict(data)
    poses = np.zeros((n, 3)) if poses is None else np.asarray(poses, dtype=float)
    return WorldCore(scenario.params, scenario, poses)


def both(tau: float, n: int = 1) -> np.ndarray:
    return np.full((n, 2), tau)


# ----------------------------------------------------------------------------- basics

def test_start_pose_rest_and_time():
    poses = np.array([[0.0, 0.0, 0.0], [1.5, -2.0, 2.5], [-3.0, 4.0, -1.0]])
    core = make_core(3, poses=poses)
    np.testing.assert_allclose(core.axle_pose(), poses, atol=1e-15)
    assert np.all(core.forward_speed() == 0) and np.all(core.omega == 0)
    assert core.wheel_angle.shape == (3, 2) and core.wheel_rate.shape == (3, 2)
    for _ in range(7):
        core.step(np.zeros((3, 2)))
    assert core.step_index == 7
    assert core.t == pytest.approx(7 * DT_CTRL, abs=1e-12)
    np.testing.assert_allclose(core.axle_pose(), poses, atol=1e-15)  # nothing moves


def test_bad_input_shapes_are_rejected():
    core = make_core(2)
    with pytest.raises(ValueError):
        core.step(np.zeros((3, 2)))
    with pytest.raises(ValueError):
        core.step(np.zeros((2, 2)), active=np.ones(3, dtype=bool))
    with pytest.raises(ValueError):
        WorldCore(P, from_dict({}), np.zeros((2, 2)))


def test_nonfinite_torque_is_replaced_by_zero():
    core = make_core(1)
    core.step(np.array([[np.nan, np.inf]]))
    assert core.nonfinite_inputs == 2
    assert np.all(core.wheels["torque"] == 0)
    assert np.all(np.isfinite(core.axle_pose()))


def test_inactive_robots_get_zero_torque():
    core = make_core(2)
    core.step(both(0.05, 2), active=np.array([True, False]))
    assert core.forward_speed()[0] > 0
    assert core.forward_speed()[1] == 0
    np.testing.assert_array_equal(core.wheels["torque"][1], [0.0, 0.0])


def test_state_arrays_are_snapshots_and_inputs_never_recompile():
    """Arrays read from the core do not change under later steps, and any array-like
    input reaches the compiled kernel with the one signature it was compiled for."""
    from platoon_sim.world import kernel

    core = make_core(2, motor="envelope")
    core.step(both(0.05, 2))
    before = (core.omega, core.forward_speed(), core.wheel_rate, core.axle_pose(), core.wheels["torque"])
    snap = [a.copy() for a in before]
    core.step([[0.03, 0.01], [0.01, 0.03]], active=[1, 1])  # lists, ints
    core.substep(np.asfortranarray(both(0.02, 2)), active=np.array([True, False]))
    core.step(both(0, 2).astype(np.float32))
    for a, b in zip(before, snap):
        np.testing.assert_array_equal(a, b)
    assert len(kernel.advance.signatures) == 1


# ----------------------------------------------------------------------------- rolling (Eq. 2)

@pytest.mark.parametrize("tau", [0.01, 0.05, 0.999 * P.tau_max(0.24)])
def test_rolling_acceleration_is_eq2(tau):
    core = make_core(1)
    a_expected = 2.0 * tau * P.traction_per_torque / P.m_t  # Eq. (2), both wheels
    v_prev = 0.0
    for k in range(30):
        core.step(both(tau))
        v = core.forward_speed()[0]
        assert (v - v_prev) / DT_CTRL == pytest.approx(a_expected, rel=1e-9)
        v_prev = v
        assert not core.wheels["slipping"].any()
        assert core.wheels["slip_speed"].max() <= 1e-12
        # rolling: both wheels at v / r, so wheel acceleration = a / r
        np.testing.assert_allclose(core.wheel_rate[0], v / P.r, rtol=1e-12)
        np.testing.assert_allclose(core.wheels["force_long"][0], tau * P.traction_per_torque, rtol=1e-9)
        np.testing.assert_allclose(core.wheels["force_lat"][0], 0.0, atol=1e-12)
        np.testing.assert_allclose(core.wheels["normal"][0], N0, rtol=1e-12)
    assert a_expected / P.r == pytest.approx(P.wheel_accel_at(tau), rel=1e-12)


def test_paper_numbers():
    """tau_max and the matching wheel acceleration with the paper's parameters (Eq. 4 with m_t)."""
    assert P.tau_max(0.24) == pytest.approx(0.0920, abs=5e-5)
    assert P.wheel_accel_at(P.tau_max(0.24)) == pytest.approx(40.9, abs=0.05)
    # with load transfer at that acceleration (docs/model.md): the fixed point
    mu, a = 0.24, P.wheel_accel_at(P.tau_max(0.24)) * P.r
    dn = P.m_t * a * P.h / (2 * (P.d + P.e))
    assert dn / N0 == pytest.approx(0.0346, abs=5e-4)
    assert P.tau_max(0.24) / (1 - mu * P.h / (P.d + P.e)) == pytest.approx(0.0953, abs=1e-4)


# ----------------------------------------------------------------------------- sliding

@pytest.mark.parametrize("mu_s,mu_k,tau", [(0.24, 0.24, 0.12), (0.30, 0.20, 0.13), (0.5, 0.45, 0.3)])
def test_sliding_above_limit(mu_s, mu_k, tau):
    assert tau > P.tau_max(mu_s)
    core = make_core(1, mu_s=mu_s, mu_k=mu_k)
    a_body = 2.0 * mu_k * N0 / P.m_t
    alpha_wheel = (tau - P.r * mu_k * N0) / P.I_wy
    v_prev, w_prev = 0.0, np.zeros(2)
    for k in range(20):
        core.step(both(tau))
        v, w = core.forward_speed()[0], core.wheel_rate[0]
        assert (v - v_prev) / DT_CTRL == pytest.approx(a_body, rel=1e-9)
        np.testing.assert_allclose((w - w_prev) / DT_CTRL, alpha_wheel, rtol=1e-9)
        v_prev, w_prev = v, w
        assert core.wheels["slipping"].all()
        np.testing.assert_allclose(core.wheels["force_long"][0], mu_k * N0, rtol=1e-9)
    # the slip speed grows linearly: r*alpha - a per second
    assert core.wheels["slip_speed"][0, 0] == pytest.approx((P.r * alpha_wheel - a_body) * 0.2, rel=1e-6)


def test_static_friction_holds_between_kinetic_and_static_limit():
    """mu_k < mu_s: a torque between the two limits does not start a slide from rest."""
    mu_s, mu_k = 0.30, 0.20
    tau = 0.5 * (P.tau_max(mu_k) + P.tau_max(mu_s))
    core = make_core(1, mu_s=mu_s, mu_k=mu_k)
    for _ in range(30):
        core.step(both(tau))
        assert not core.wheels["slipping"].any()
    # ... but once sliding (pushed over the static limit) it keeps sliding at that torque,
    # because the kinetic friction cannot hold it: no chatter back to sticking.
    core = make_core(1, mu_s=mu_s, mu_k=mu_k)
    core.step(both(1.2 * P.tau_max(mu_s)))
    assert core.wheels["slipping"].all()
    for _ in range(30):
        core.step(both(tau))
        assert core.wheels["slipping"].all()
        np.testing.assert_allclose(core.wheels["force_long"][0], mu_k * N0, rtol=1e-9)


def test_restick_after_torque_removed():
    mu = 0.24
    core = make_core(1, mu_s=mu)
    for _ in range(30):
        core.step(both(0.13))
    assert core.wheels["slipping"].all()
    h0 = core.momentum_like()[0]
    slip0 = core.forward_speed()[0] - P.r * core.wheel_rate[0, 0]  # < 0: wheels spin faster
    assert slip0 < 0
    # With zero torque each wheel's friction mu N speeds the body up (2 mu N / m_t) and
    # spins the wheel down (r mu N / I_wy): the slip v - r w closes at mu N (2/m_t + r^2/I_wy).
    # Then both roll at v = h / (m_t + 2 I_wy / r^2), h conserved throughout.
    t_restick = -slip0 / (mu * N0 * (2.0 / P.m_t + P.r**2 / P.I_wy))
    v_final = h0 / (P.m_t + 2.0 * P.I_wy / P.r**2)
    t = 0.0
    restuck_at = None
    for k in range(200):
        core.substep(both(0.0))
        t += DT
        assert core.momentum_like()[0] == pytest.approx(h0, rel=1e-12)
        if restuck_at is None and not core.wheels["slipping"].any():
            restuck_at = t
    assert restuck_at == pytest.approx(t_restick, abs=1.01 * DT)
    assert core.forward_speed()[0] == pytest.approx(v_final, rel=1e-12)
    np.testing.assert_allclose(core.wheel_rate[0], v_final / P.r, rtol=1e-12)
    for _ in range(20):  # stays rolling, no chatter
        core.step(both(0.0))
        assert not core.wheels["slipping"].any()
        assert core.forward_speed()[0] == pytest.approx(v_final, rel=1e-12)


def test_momentum_invariant_on_a_straight_line():
    """d/dt(m_t v + I_wy (w_R + w_L)/r) = (tau_R + tau_L)/r whatever slips."""
    rng = np.random.default_rng(3)
    core = make_core(1, mu_s=0.3, mu_k=0.22)
    h = core.momentum_like()[0]
    slipped = 0
    for _ in range(200):
        tau = rng.uniform(-0.2, 0.2)
        core.step(both(tau))
        h += 2.0 * tau / P.r * DT_CTRL
        assert core.momentum_like()[0] == pytest.approx(h, rel=1e-9, abs=1e-12)
        slipped += core.wheels["slipping"].any()
        assert abs(core.axle_pose()[0, 1]) < 1e-12 and abs(core.axle_pose()[0, 2]) < 1e-12
    assert 10 < slipped < 200  # both regimes visited


# ----------------------------------------------------------------------------- yaw and curves

def rolling_ode(tau_r: float, tau_l: float, pose0, duration: float, h: float = 1e-3):
    """RK4 of the rolling differential-drive dynamics with the CoM d ahead of the axle:

        m_eff v' = (tau_R + tau_L)/r + m_t d w^2
        I_eff w' = b (tau_R - tau_L)/r - m_t d w v
    with m_eff = m_t + 2 I_wy/r^2 and I_eff = I_z + m_t d^2 + 2 I_wy b^2/r^2 (about the axle).
    """
    m_eff = P.m_t + 2 * P.I_wy / P.r**2
    i_eff = P.I_z + P.m_t * P.d**2 + 2 * P.I_wy * P.b**2 / P.r**2

    def rhs(s):
        _, _, phi, v, w = s
        return np.array([v * math.cos(phi), v * math.sin(phi), w,
                         ((tau_r + tau_l) / P.r + P.m_t * P.d * w * w) / m_eff,
                         (P.b * (tau_r - tau_l) / P.r - P.m_t * P.d * w * v) / i_eff])

    s = np.array([*pose0, 0.0, 0.0], dtype=float)
    for _ in range(int(round(duration / h))):
        k1 = rhs(s)
        k2 = rhs(s + h / 2 * k1)
        k3 = rhs(s + h / 2 * k2)
        k4 = rhs(s + h * k3)
        s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return s


def test_turn_in_place():
    tau = 0.02
    core = make_core(1, mu_s=0.6)
    i_eff = P.I_z + P.m_t * P.d**2 + 2 * P.I_wy * P.b**2 / P.r**2
    assert i_eff == pytest.approx(P.I_eff, rel=1e-12)
    wdot0 = 2 * P.b * tau / (P.r * i_eff)
    core.step(np.array([[tau, -tau]]))  # right wheel forward: turns left (omega > 0)
    assert core.omega[0] / DT_CTRL == pytest.approx(wdot0, rel=1e-6)
    for _ in range(29):
        core.step(np.array([[tau, -tau]]))
        assert not core.wheels["slipping"].any()
        assert abs(core.lateral_speed()[0]) < 1e-12
    ode = rolling_ode(tau, -tau, (0, 0, 0), 0.3)
    pose = core.axle_pose()[0]
    assert core.omega[0] == pytest.approx(ode[4], rel=2e-3)
    assert pose[2] == pytest.approx(ode[2], rel=5e-3)
    # the axle midpoint only creeps forward (second order: m d w^2 / m_eff), never sideways
    assert np.hypot(pose[0], pose[1]) < 1e-3
    assert pose[0] == pytest.approx(ode[0], abs=5e-5)
    w_r, w_l = core.wheel_rate[0]
    assert (w_r - w_l) * P.r / (2 * P.b) == pytest.approx(core.omega[0], rel=1e-12)  # rolling
    assert (w_r + w_l) * P.r / 2 == pytest.approx(core.forward_speed()[0], rel=1e-9, abs=1e-15)


@pytest.mark.parametrize("tau_r,tau_l", [(0.04, 0.01), (-0.02, 0.03), (0.06, 0.06)])
def test_curved_rolling_matches_ode(tau_r, tau_l):
    pose0 = (0.3, -0.2, 0.4)
    core = make_core(1, mu_s=1.0, poses=[pose0])
    for _ in range(150):
        core.step(np.array([[tau_r, tau_l]]))
        assert not core.wheels["slipping"].any()
        assert core.wheels["slip_speed"].max() < 1e-12
    ode = rolling_ode(tau_r, tau_l, pose0, 1.5)
    pose = core.axle_pose()[0]
    assert np.hypot(pose[0] - ode[0], pose[1] - ode[1]) < 1e-3  # O(dt) integration error
    assert pose[2] == pytest.approx(ode[2], abs=3e-3)
    assert core.forward_speed()[0] == pytest.approx(ode[3], abs=1e-3)
    assert core.omega[0] == pytest.approx(ode[4], abs=2e-3)


def test_lateral_slide_decelerates_at_kinetic_friction():
    mu = 0.3
    core = make_core(1, mu_s=mu)
    v0 = 0.3
    core.set_velocity(forward=0.0, lateral=v0, omega=0.0)
    core.substep(both(0.0))
    # first substep: both wheels slide sideways at mu N each (the yaw the lateral force
    # induces tilts the forces only at the next substeps)
    a_lat = (core.body_velocity()[0, 1] - v0) / DT
    assert a_lat == pytest.approx(-2 * mu * N0 / P.m_t, rel=1e-3)
    assert core.wheels["slipping"].all()
    for _ in range(100):
        core.step(both(0.0))
    assert not core.wheels["slipping"].any()  # stopped sliding within a second
    assert abs(core.lateral_speed()[0]) < 1e-9


def test_load_transfer_raises_the_limit():
    mu = 0.24
    tau_lt = P.tau_max(mu) / (1 - mu * P.h / (P.d + P.e))  # fixed point with load transfer
    for lt, tau, slips in [(False, 0.998 * P.tau_max(mu), False), (False, 1.01 * P.tau_max(mu), True),
                           (True, 1.02 * P.tau_max(mu), False), (True, 0.998 * tau_lt, False),
                           (True, 1.005 * tau_lt, True)]:
        core = make_core(1, mu_s=mu, load_transfer=lt)
        slipped = False
        for k in range(60):  # ramp the torque over 0.4 s, then hold
            core.step(both(tau * min(1.0, (k + 1) / 40)))
            slipped |= bool(core.wheels["slipping"].any())
        assert slipped == slips, (lt, tau)
        if lt and not slips:
            a = 2 * tau * P.traction_per_torque / P.m_t
            np.testing.assert_allclose(core.wheels["normal"][0],
                                       N0 + P.m_t * a * P.h / (2 * (P.d + P.e)), rtol=1e-9)


# ----------------------------------------------------------------------------- motor

def test_motor_envelope_clips_at_peak_and_follows_the_motor_line():
    peak, stall, w0 = P.motor_peak_torque, P.motor_stall_torque, P.motor_no_load_speed
    # at rest: the peak in both directions
    assert envelope_torque(1.0, 0.0, peak, stall, w0) == pytest.approx(peak)
    assert envelope_torque(-1.0, 0.0, peak, stall, w0) == pytest.approx(-peak)
    assert envelope_torque(0.05, 0.0, peak, stall, w0) == pytest.approx(0.05)
    # motoring: min(peak, stall (1 - w/w0)), zero at and beyond no-load speed
    for frac in (0.5, 0.85, 0.9, 0.95, 0.99):
        w = frac * w0
        expected = min(peak, stall * (1 - frac))
        assert envelope_torque(1.0, w, peak, stall, w0) == pytest.approx(expected)
        assert envelope_torque(-1.0, -w, peak, stall, w0) == pytest.approx(-expected)
    assert envelope_torque(1.0, w0, peak, stall, w0) == 0.0
    assert envelope_torque(1.0, 1.2 * w0, peak, stall, w0) == 0.0  # never negative
    # braking against the rotation: up to the peak
    assert envelope_torque(-1.0, 0.9 * w0, peak, stall, w0) == pytest.approx(-peak)
    assert envelope_torque(1.0, -1.2 * w0, peak, stall, w0) == pytest.approx(peak)
    # vectorised, and the ideal model passes through
    out = envelope_torque(np.array([[1.0, -1.0]]), np.array([[w0, 0.0]]), peak, stall, w0)
    np.testing.assert_allclose(out, [[0.0, -peak]])
    scenario = from_dict({"motor": {"model": "ideal"}})
    np.testing.assert_array_equal(Motor(P, scenario.motor).apply(np.array([5.0, -5.0]), np.zeros(2)), [5.0, -5.0])


def test_free_spinning_wheel_stops_accelerating_at_no_load_speed():
    """Wheels on a floor with almost no grip spin up to the no-load speed, not beyond."""
    core = make_core(1, mu_s=1e-4, motor="envelope")
    for _ in range(300):
        core.step(both(1.0))
    w = core.wheel_rate[0]
    assert np.all(w <= P.motor_no_load_speed + 1e-9)
    assert w[0] == pytest.approx(P.motor_no_load_speed, rel=0.02)
    assert core.wheels["torque"][0, 0] < 0.1 * P.motor_peak_torque
