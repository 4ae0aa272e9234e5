"""Property tests of the world: Coulomb conditions, determinism, dissipation, surface."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from platoon_sim.protocol.scenario.params import RobotParams
from platoon_sim.protocol.scenario.spec import from_dict
from platoon_sim.world import WorldCore
from platoon_sim.world.contact import ContactSolver
from platoon_sim.world.surface import Surface

P = RobotParams()
DT = 0.001
FAST = settings(max_examples=40, deadline=None)

torque = st.one_of(st.floats(-0.3, 0.3), st.floats(-0.05, 0.05))
speed = st.floats(-1.0, 1.0)


def small_or(limit: float):
    """Zero, small or anything up to `limit`: so that rolling, sticking and sliding all occur."""
    return st.one_of(st.just(0.0), st.floats(-0.01 * limit, 0.01 * limit), st.floats(-limit, limit))


# (tau_R, tau_L, forward, lateral, omega, slip_R, slip_L)
robot_state = st.tuples(torque, torque, speed, small_or(0.3), small_or(4.0), small_or(0.5), small_or(0.5))


def make_core(states, mu_s, ratio, variation, seed=1, grip_spread=0.0):
    scenario = from_dict({
        "sim": {"seed": seed},
        "surface": {"mu_s": mu_s, "mu_k": mu_s * ratio, "variation": variation, "length_scale": 0.3,
                    "wheel_grip_spread": grip_spread},
        "motor": {"model": "ideal"},
    })
    n = len(states)
    poses = np.column_stack((np.arange(n) * 0.37, np.arange(n) * -0.21, np.arange(n) * 0.9))
    core = WorldCore(scenario.params, scenario, poses)
    s = np.array(states, dtype=float)
    u_x, u_y, w = s[:, 2], s[:, 3], s[:, 4]
    rolling = np.column_stack(((u_x + P.b * w) / P.r, (u_x - P.b * w) / P.r))
    core.set_velocity(u_x, u_y, w, wheel_rate=rolling + s[:, 5:7] / P.r)  # with some slip
    return core, s[:, :2]


def check_coulomb(core: WorldCore) -> None:
    c = core.contact
    force = np.hypot(c["force_long"], c["force_lat"])
    limit_s = c["mu_s"] * c["normal"]
    limit_k = c["mu_k"] * c["normal"]
    # |F| <= mu_s N at every wheel, always
    assert np.all(force <= limit_s * (1 + 1e-9) + 1e-12)
    stick = ~c["sliding"]
    # a wheel that is not sliding has zero slip
    assert np.all(c["slip_speed"][stick] <= 1e-9)
    # a sliding wheel: |F| = mu_k N, opposite to its slip velocity
    slide = c["sliding"]
    np.testing.assert_allclose(force[slide], limit_k[slide], rtol=1e-9)
    dot = c["force_long"] * c["slip_long"] + c["force_lat"] * c["slip_lat"]
    cos = dot[slide] / (force[slide] * c["slip_speed"][slide])
    assert np.all(cos <= -1 + 1e-7)


@FAST
@given(states=st.lists(robot_state, min_size=1, max_size=6), mu_s=st.floats(0.05, 1.0),
       ratio=st.floats(0.5, 1.0), variation=st.floats(0.0, 0.3), grip=st.floats(0.0, 0.3))
def test_coulomb_conditions_every_substep(states, mu_s, ratio, variation, grip):
    core, tau = make_core(states, mu_s, ratio, variation, grip_spread=grip)
    for _ in range(12):
        core.substep(tau)
        check_coulomb(core)
        assert np.all(core.wheels["slip_speed"][~core.wheels["slipping"]] <= 1e-8)


@FAST
@given(states=st.lists(robot_state, min_size=1, max_size=6), mu_s=st.floats(0.05, 1.0),
       ratio=st.floats(0.5, 1.0))
def test_zero_torque_never_adds_kinetic_energy(states, mu_s, ratio):
    core, _ = make_core(states, mu_s, ratio, 0.05, grip_spread=0.1)
    energy = core.kinetic_energy()
    for _ in range(25):
        core.substep(np.zeros((len(states), 2)))
        new = core.kinetic_energy()
        assert np.all(new <= energy * (1 + 1e-12) + 1e-15)
        energy = new


@settings(max_examples=15, deadline=None)
@given(states=st.lists(robot_state, min_size=1, max_size=5), mu_s=st.floats(0.05, 1.0),
       ratio=st.floats(0.5, 1.0), seed=st.integers(0, 2**31))
def test_step_is_deterministic(states, mu_s, ratio, seed):
    runs = []
    for _ in range(2):
        core, tau = make_core(states, mu_s, ratio, 0.1, seed=seed, grip_spread=0.05)
        for k in range(4):
            core.step(tau * (1 - 0.3 * k))
        runs.append((core.axle_pose(), core.forward_speed(), core.omega.copy(), core.wheel_angle,
                     core.wheel_rate, *core.wheels.values()))
    for a, b in zip(*runs):
        np.testing.assert_array_equal(a, b)


@settings(max_examples=25, deadline=None)
@given(torques=st.lists(st.floats(-0.3, 0.3), min_size=3, max_size=12), mu_s=st.floats(0.05, 1.0),
       ratio=st.floats(0.5, 1.0))
def test_straight_line_momentum_balance(torques, mu_s, ratio):
    core, _ = make_core([(0, 0, 0, 0, 0, 0, 0)], mu_s, ratio, 0.0)
    h = core.momentum_like()[0]
    for tau in torques:
        core.step(np.array([[tau, tau]]))
        h += 2 * tau / P.r * 0.01
        assert core.momentum_like()[0] == pytest.approx(h, rel=1e-9, abs=1e-12)


# ----------------------------------------------------------------------------- contact solver

@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31), scale=st.sampled_from([1e-5, 1e-3, 1e-1, 1.0]))
def test_contact_solver_kkt(seed, scale):
    """The exact solver: stick with zero slip inside the static disk, else slide on the
    kinetic disk against the slip; checked on many random inputs at once."""
    rng = np.random.default_rng(seed)
    n = 400
    solver = ContactSolver(P)
    a0, a1, c = rng.normal(0, scale, (3, n)) * rng.choice([0.0, 0.1, 1.0], (3, n))
    R = rng.uniform(0.05, 1.0, n) * P.normal_load * DT
    Rs0, Rs1 = R * rng.uniform(0.7, 1.3, n), R * rng.uniform(0.7, 1.3, n)
    Rk0, Rk1 = Rs0 * rng.uniform(0.5, 1, n), Rs1 * rng.uniform(0.5, 1, n)
    P0x, P1x, P0y, P1y, sl0, sl1 = solver.solve(a0, a1, c, Rs0, Rs1, Rk0, Rk1)
    s = np.vstack((a0, a1, c)) + solver.A @ np.vstack((P0x, P1x, P0y + P1y))
    for Px, Py, sx, sl, Rs, Rk in ((P0x, P0y, s[0], sl0, Rs0, Rk0), (P1x, P1y, s[1], sl1, Rs1, Rk1)):
        F = np.hypot(Px, Py)
        slip = np.hypot(sx, s[2])
        assert np.all(F <= Rs * (1 + 1e-9))
        assert np.all(slip[~sl] <= 1e-12 * (scale + 1))
        np.testing.assert_allclose(F[sl], Rk[sl], rtol=1e-9)
        assert np.all(-(Px * sx + Py * s[2])[sl] >= (1 - 1e-7) * (F * slip)[sl])
    assert solver.fallbacks == 0


def test_contact_solver_dissipates():
    """The impulses minimise 1/2 P'AP + P's0, which is the kinetic-energy change: never > 0."""
    rng = np.random.default_rng(7)
    n = 2000
    solver = ContactSolver(P)
    s0 = rng.normal(0, 0.05, (3, n))
    R = rng.uniform(0.05, 1.0, n) * P.normal_load * DT
    P0x, P1x, P0y, P1y, _, _ = solver.solve(*s0, R, R * 1.1, R * 0.8, R * 0.9)
    Pred = np.vstack((P0x, P1x, P0y + P1y))
    d_energy = np.einsum("in,in->n", Pred, s0) + 0.5 * np.einsum("in,ij,jn->n", Pred, solver.A, Pred)
    assert np.all(d_energy <= 1e-15)


# ----------------------------------------------------------------------------- surface

@FAST
@given(mu_s=st.floats(0.05, 1.0), ratio=st.floats(0.3, 1.0), variation=st.floats(0.0, 0.9),
       length=st.floats(0.05, 3.0), seed=st.integers(0, 2**40))
def test_surface_mu_stays_in_band(mu_s, ratio, variation, length, seed):
    cfg = from_dict({"surface": {"mu_s": mu_s, "mu_k": mu_s * ratio, "variation": variation,
                                 "length_scale": length}}).surface
    s = Surface(cfg, seed)
    rng = np.random.default_rng(seed % 1000)
    x, y = rng.uniform(-50, 50, (2, 500))
    ms, mk = s.mu(x, y)
    assert ms.shape == x.shape
    assert np.all(ms >= mu_s * (1 - 1e-12)) and np.all(ms <= mu_s * (1 + variation) * (1 + 1e-12))
    np.testing.assert_allclose(mk / ms, ratio, rtol=1e-9)


def test_surface_is_seeded_smooth_and_differs_left_right():
    cfg = from_dict({"surface": {"variation": 0.05, "length_scale": 0.4}}).surface
    a, b, other = Surface(cfg, 5), Surface(cfg, 5), Surface(cfg, 6)
    x, y = np.random.default_rng(0).uniform(-10, 10, (2, 1000))
    np.testing.assert_array_equal(a.mu(x, y)[0], b.mu(x, y)[0])
    assert not np.allclose(a.mu(x, y)[0], other.mu(x, y)[0])
    f = a.texture(x, y)
    assert f.min() >= 0 and f.max() <= 1 and f.max() - f.min() > 0.5  # uses the band
    # smooth: 1 mm apart changes little; 0.21 m apart (the wheel track) differs
    assert np.max(np.abs(a.texture(x + 1e-3, y) - f)) < 0.05
    assert np.mean(np.abs(a.texture(x, y + 0.21) - f)) > 0.05
    # in the world, left and right wheels sample different spots
    scenario = from_dict({"surface": {"variation": 0.05}, "sim": {"seed": 5}})
    core = WorldCore(scenario.params, scenario, np.column_stack((x[:50], y[:50], x[50:100])))
    core.substep(np.zeros((50, 2)))
    mu = core.contact["mu_s"]
    assert np.mean(np.abs(mu[0] - mu[1])) > 1e-3 * 0.24


def test_surface_patches():
    cfg = from_dict({"surface": {"mu_s": 0.3, "mu_k": 0.24, "variation": 0.05, "patches": [
        {"x_min": 1.0, "x_max": 2.0, "mu_s": 0.1},
        {"x_min": 1.5, "x_max": 3.0, "y_min": -0.5, "y_max": 0.5, "mu_s": 0.6, "mu_k": 0.5},
    ]}}).surface
    s = Surface(cfg, 1)
    ms, mk = s.mu(np.array([1.2, 1.2, 1.7, 1.7, 2.5, 2.5, 0.5]), np.array([0.0, 7.0, 0.0, 2.0, 0.0, 0.6, 0.0]))
    np.testing.assert_allclose(ms[:5], [0.1, 0.1, 0.6, 0.1, 0.6])
    np.testing.assert_allclose(mk[:5], [0.1 * 0.24 / 0.3, 0.1 * 0.24 / 0.3, 0.5, 0.1 * 0.24 / 0.3, 0.5])
    assert 0.3 <= ms[5] <= 0.3 * 1.05 and 0.3 <= ms[6] <= 0.3 * 1.05  # outside: the floor
    # a robot driving onto the spill starts to slide at a torque the floor holds
    scenario = from_dict({"surface": {"mu_s": 0.24, "mu_k": 0.24, "variation": 0.0,
                                      "patches": [{"x_min": 0.3, "x_max": 5.0, "mu_s": 0.1}]},
                          "motor": {"model": "ideal"}})
    core = WorldCore(scenario.params, scenario, np.zeros((1, 3)))
    tau = 0.8 * P.tau_max(0.24)
    slipping_at = None
    for k in range(200):
        core.step(np.array([[tau, tau]]))
        wheel_x = core.axle_pose()[0, 0]
        if core.wheels["slipping"].any():
            slipping_at = wheel_x
            break
    assert slipping_at is not None and 0.3 <= slipping_at <= 0.3 + 0.02


def test_tyre_grip_multipliers():
    cfg = from_dict({"surface": {"wheel_grip_spread": 0.05}}).surface
    g = Surface(cfg, 8).grip(500)
    assert g.shape == (2, 500)
    assert g.min() >= 1.0 and g.max() <= 1.05 and g.max() - g.min() > 0.04
    np.testing.assert_array_equal(g, Surface(cfg, 8).grip(500))
    assert not np.array_equal(g, Surface(cfg, 9).grip(500))
    assert Surface(from_dict({"surface": {"wheel_grip_spread": 0.0}}).surface, 8).grip(5) is None
    # in the world each wheel's coefficients carry its own multiplier
    scenario = from_dict({"surface": {"variation": 0.0, "wheel_grip_spread": 0.05}, "sim": {"seed": 8}})
    core = WorldCore(scenario.params, scenario, np.zeros((500, 3)))
    core.substep(np.zeros((500, 2)))
    np.testing.assert_allclose(core.contact["mu_s"], 0.24 * g)


def test_dd_fallback_agrees_with_newton():
    """The globally convergent fallback of the both-sliding solve gives the same impulses."""
    rng = np.random.default_rng(3)
    n = 600
    solver = ContactSolver(P)
    a0, a1, c = rng.normal(0, 0.01, (3, n)) * rng.choice([0.01, 1.0], (3, n))
    R0, R1 = rng.uniform(0.2, 5, (2, n)) * 1e-3
    r = solver.solve_fixed(a0, a1, c, R0, R1)
    dd = np.flatnonzero(r[4] & r[5])
    assert dd.size > 100
    fallback = solver.continuation(a0[dd], a1[dd], c[dd], R0[dd], R1[dd])
    for got, newton in zip(fallback, r[:4]):
        np.testing.assert_allclose(got, newton[dd], rtol=0, atol=1e-9 * R0.max())
