"""Friction estimator (encoders + own torques + overhead camera) on synthetic data, and the
adaptive limiter closed around a small stick/slip model of the robot's own."""
from __future__ import annotations

import math

import numpy as np
import pytest

from platoon_sim.protocol.wire.messages import CameraPoses, CameraRobot, Sensors
from platoon_sim.protocol.scenario.params import RobotParams
from platoon_sim.protocol.scenario.spec import from_dict
from platoon_sim.robot_agent.core import RobotCore
from platoon_sim.robot_agent.encoder import Encoder
from platoon_sim.robot_agent.estimator import FrictionEstimator

P = RobotParams()
N = P.normal_load
DT = 0.01
CAM_DT = 1.0 / 30.0


def make(**est):
    sc = from_dict({"robots": {"count": 2}, "estimator": est})
    return FrictionEstimator(sc, 1)


def feed(est, motion, T, seed=0, noise=0.001, rid=1, drop=0.0, latency=0.0, frozen=None):
    """Drive an estimator with a motion(t) -> (x, y, phi, theta_r, theta_l, tau_r, tau_l),
    the encoder counts of its wheel angles, and a noisy 30 Hz camera. Returns mu over time."""
    rng = np.random.default_rng(seed)
    enc = Encoder(P.encoder_cpr)
    frame, mus = 0, []
    pending: list[CameraPoses] = []
    for k in range(int(round(T / DT)) + 1):
        t = k * DT
        while frame * CAM_DT <= t - latency + 1e-12:
            tc = frame * CAM_DT
            x, y, phi, *_ = motion(tc)
            if rng.random() >= drop:
                pending.append(CameraPoses(t=tc + latency, t_capture=tc, frame=frame, robots=[
                    CameraRobot(id=rid + 1, x=0.0, y=0.0, phi=0.0),  # someone else
                    CameraRobot(id=rid, x=x + rng.normal(0, noise), y=y + rng.normal(0, noise),
                                phi=phi + rng.normal(0, 0.00175))]))
            frame += 1
        for f in pending:
            est.on_camera(f)
        pending = []
        _, _, _, th_r, th_l, tau_r, tau_l = motion(t)
        counts = enc.read(th_r, th_l, frozen=bool(frozen and frozen(t)))
        est.update(t, *enc.angles(counts))
        est.record_torque(t, tau_r, tau_l)
        mus.append(est.mu)
    return np.array(mus)


def sliding_start(mu, tau, v0=0.0):
    """Closed form: both wheels under constant torque tau sliding from the start with a
    wheel surface speed v0 equal to the ground speed (straight line along x)."""
    alpha = (tau - math.copysign(P.r * mu * N, tau)) / P.I_wy  # wheel angular acceleration
    a = math.copysign(2 * mu * N / P.m_t, tau)  # ground acceleration

    def motion(t):
        x = v0 * t + 0.5 * a * t * t
        th = v0 / P.r * t + 0.5 * alpha * t * t
        return x, 0.0, 0.0, th, th, tau, tau
    return motion


def test_sliding_wheels_give_mu_from_the_first_slide():
    mus = feed(make(), sliding_start(0.192, 0.10), T=1.0)
    assert mus[0] == pytest.approx(0.24)
    assert abs(mus[int(0.5 / DT)] - 0.192) < 0.1 * 0.192  # within 10 % half a second in
    assert abs(mus[-1] - 0.192) < 0.05 * 0.192
    assert mus[-1] <= 0.192  # the published estimate errs low


def test_braking_slide_is_sign_aware():
    # wheels braked hard while the robot rolls at 1 m/s: wheel surface slower than the ground
    mus = feed(make(), sliding_start(0.192, -0.10, v0=1.0), T=0.8)
    assert abs(mus[-1] - 0.192) < 0.05 * 0.192


def test_estimate_rises_to_a_higher_floor_too():
    # the limiter not adaptive, a floor grippier than nominal: sliding says so
    mus = feed(make(initial_mu=0.15), sliding_start(0.24, 0.12), T=1.0)
    assert abs(mus[-1] - 0.24) < 0.05 * 0.24


def test_camera_latency_and_dropped_frames():
    mus = feed(make(), sliding_start(0.192, 0.10), T=1.2, latency=0.05, drop=0.3, seed=3)
    assert abs(mus[-1] - 0.192) < 0.06 * 0.192


def test_other_robots_slides_are_not_ours():
    est = make()
    feed(est, sliding_start(0.15, 0.10), T=1.0, rid=2)  # the camera's robot 2 slides; ours has no frames
    assert est.mu == 0.24 and est.samples == 0


def rolling(amp=0.05, stop=False):
    """Ideal rolling straight-line motion under a varying torque (no slip at all)."""
    dt = 0.0005
    ts = np.arange(0.0, 30.0 + dt, dt)
    tau = np.zeros_like(ts) if stop else amp * np.sin(1.3 * ts) + 0.02 * np.sin(7.0 * ts)
    v = np.concatenate([[0.0], np.cumsum(2 * tau[:-1] / (P.r * P.m_eff) * dt)]) + (0.0 if stop else 0.35)
    x = np.concatenate([[0.0], np.cumsum(v[:-1] * dt)])

    def motion(t):
        i = min(int(round(t / dt)), len(ts) - 1)
        # torque held over the control step, as the core does
        j = min(int(round(math.floor(t / DT + 1e-9) * DT / dt)), len(ts) - 1)
        return x[i], 0.0, 0.0, x[i] / P.r, x[i] / P.r, tau[j], tau[j]
    return motion


@pytest.mark.parametrize("seed", [0, 1])
def test_rolling_with_camera_noise_learns_nothing(seed):
    est = make()
    mus = feed(est, rolling(), T=20.0, seed=seed, noise=0.0015)
    assert np.all(mus == 0.24) and est.samples == 0


def test_standstill_learns_nothing():
    est = make()
    mus = feed(est, rolling(stop=True), T=10.0, noise=0.003)
    assert np.all(mus == 0.24) and est.samples == 0


def test_frozen_encoder_does_not_fake_a_friction():
    est = make()
    mus = feed(est, rolling(amp=0.02), T=8.0, frozen=lambda t: 2.0 <= t < 4.0)
    assert np.all(np.abs(mus - 0.24) < 0.02 * 0.24)


def test_rolling_lower_bound_lifts_a_low_start():
    est = make(initial_mu=0.05)
    mus = feed(est, rolling(amp=0.08), T=20.0)
    # |F| / N of the rolling wheel reaches about 0.08 * traction_per_torque / N ~ 0.2
    peak_force = 0.1 * P.traction_per_torque / N
    assert 0.1 < mus[-1] <= 1.05 * peak_force


def test_disabled_estimator_keeps_its_start_value():
    est = make(enabled=False, initial_mu=0.2)
    mus = feed(est, sliding_start(0.12, 0.10), T=1.0)
    assert np.all(mus == 0.2)


# ------------------------------------------------------------------ closed loop with slip

class SlipRobot:
    """A robot with longitudinal Coulomb stick/slip at each wheel (no lateral slip, CoM at
    the axle midpoint), solved at the velocity level per substep: both wheels are first
    assumed to stick; a wheel whose required force exceeds mu N slides at mu N."""

    def __init__(self, mu, pose=(0.0, 0.0, 0.0), seed=0, noise=0.001, sub=10):
        self.mu = mu
        self.x, self.y, self.phi = pose
        self.v = self.w = self.wr = self.wl = self.th_r = self.th_l = 0.0
        self.t, self.k, self.frame, self.sub = 0.0, 0, 0, sub
        self.rng, self.noise = np.random.default_rng(seed), noise
        self.pending: list[CameraPoses] = []
        self.slipping = False
        im, ib, iw = 1 / P.m_t, P.b ** 2 / P.I_o, P.r ** 2 / P.I_wy
        self.A = np.array([[im + ib + iw, im - ib], [im - ib, im + ib + iw]])
        self._camera()

    def _camera(self):
        n = self.noise
        self.pending.append(CameraPoses(t=self.frame * CAM_DT, frame=self.frame, robots=[CameraRobot(
            id=1, x=self.x + self.rng.normal(0, n), y=self.y + self.rng.normal(0, n),
            phi=self.phi + self.rng.normal(0, 0.00175))]))
        self.frame += 1

    def sensors(self):
        return Sensors(step=self.k, t=self.k * DT, wheel_angle_r=self.th_r, wheel_angle_l=self.th_l)

    def frames(self):
        out, self.pending = self.pending, []
        return out

    def advance(self, tr, tl):
        h, lim, r, b = DT / self.sub, self.mu(self.x) * N, P.r, P.b
        self.slipping = False
        for _ in range(self.sub):
            s0 = np.array([self.v + b * self.w - r * self.wr - h * r * tr / P.I_wy,
                           self.v - b * self.w - r * self.wl - h * r * tl / P.I_wy])
            F = np.linalg.solve(self.A, -s0 / h)
            over = np.abs(F) > lim
            if over.all():
                F = np.sign(F) * lim
            elif over.any():
                i = int(np.argmax(over))
                j = 1 - i
                F[i] = math.copysign(lim, F[i])
                F[j] = (-s0[j] / h - self.A[j, i] * F[i]) / self.A[j, j]
                if abs(F[j]) > lim:
                    F[j] = math.copysign(lim, F[j])
            self.slipping |= bool(over.any())
            self.v += h * (F[0] + F[1]) / P.m_t
            self.w += h * b * (F[0] - F[1]) / P.I_o
            self.wr += h * (tr - r * F[0]) / P.I_wy
            self.wl += h * (tl - r * F[1]) / P.I_wy
            self.th_r += h * self.wr
            self.th_l += h * self.wl
            self.x += h * self.v * math.cos(self.phi)
            self.y += h * self.v * math.sin(self.phi)
            self.phi += h * self.w
            self.t += h
            while self.frame * CAM_DT <= self.t + 1e-9:
                self._camera()
        self.k += 1


#: three hard speed-ups and slow-downs (1.5 m/s^2: more than the 0.192 floor allows)
HARD = {"t": [0.0, 0.3, 2.0, 2.3, 4.0, 4.3, 6.0, 6.3, 8.0], "v": [0.0, 0.45, 0.45, 0.0, 0.0, 0.45, 0.45, 0.0, 0.0]}


def drive(profile, mu, adaptive, T=8.0, mode="track", seed=0):
    sc = from_dict({"robots": {"count": 1, "start": [[0.0, 0.0, 0.0]]}, "profile": profile,
                    "control": {"mode": mode}, "limiter": {"enabled": True, "adaptive": adaptive}})
    core = RobotCore(sc, 1)
    robot = SlipRobot(mu, seed=seed)
    rows = []
    for _ in range(int(T / DT)):
        for f in robot.frames():
            core.on_camera(f)
        out = core.step(robot.sensors(), None)
        robot.advance(out.cmd.tau_r, out.cmd.tau_l)
        rows.append((out.status.t, robot.slipping, out.status.mu_estimate, out.status.tau_limit))
    return rows


def episodes(rows):
    """(start, end) times of the slip episodes."""
    eps, start = [], None
    for t, slipping, *_ in rows:
        if slipping and start is None:
            start = t
        if not slipping and start is not None:
            eps.append((start, t))
            start = None
    return eps


def test_adaptive_limiter_learns_the_low_floor_in_the_first_slide_and_stops_slipping():
    floor = 0.192  # 20 % below the nominal 0.24
    fixed = episodes(drive(HARD, lambda x: floor, adaptive=False))
    assert len(fixed) >= 3  # the fixed limit lets every hard speed change slide
    rows = drive(HARD, lambda x: floor, adaptive=True)
    eps = episodes(rows)
    assert len(eps) == 1, eps  # only the first one
    # the estimate lands (in one step: the first slide replaces the prior) at the slide's
    # end, about a camera window plus the edge margins after it began
    settled = next(t for t, _, mu, _ in rows if abs(mu - floor) < 0.1 * floor)
    assert settled <= eps[0][1] + 0.05
    after = [mu for t, _, mu, _ in rows if t >= settled]
    assert all(abs(mu - floor) < 0.1 * floor for mu in after)
    assert all(lim <= P.tau_max(floor) for t, _, _, lim in rows if t >= settled)


def test_adaptive_limiter_in_the_paper_open_loop_test():
    rows = drive({"t": [0.0, 1.0], "v": [0.0, 0.0]}, lambda x: 0.192, adaptive=True, T=2.0, mode="open_loop")
    eps = episodes(rows)
    assert len(eps) == 1 and eps[0][1] < 0.7
    assert abs(rows[-1][2] - 0.192) < 0.1 * 0.192


def test_spill_reopens_the_estimate():
    # learns 0.192 on the floor, then meets a spill of 0.12 from x = 1.2 m
    spill = {"t": [0.0, 0.3, 2.0, 2.3, 3.0, 3.3, 5.0, 5.3, 6.0], "v": [0.0, 0.45, 0.45, 0.0, 0.0, 0.45, 0.45, 0.0, 0.0]}
    rows = drive(spill, lambda x: 0.12 if x > 0.9 else 0.192, adaptive=True, T=6.0)
    before = [mu for t, _, mu, _ in rows if 2.0 < t < 3.0]
    assert all(abs(mu - 0.192) < 0.1 * 0.192 for mu in before)
    assert abs(rows[-1][2] - 0.12) < 0.1 * 0.12


def test_camera_position_interpolates_between_frames_like_numpy():
    """The robot runs without numpy (it starts faster); its interpolation of the camera
    history must give numpy.interp's values to the bit, before, between, on and after frames."""
    rng = np.random.default_rng(3)
    est = make()
    assert est.camera_position(0.1) is None
    times = np.cumsum(rng.uniform(0.01, 0.05, 40))
    for frame, tc in enumerate(times):
        est.on_camera(CameraPoses(t=tc, t_capture=tc, frame=frame, robots=[
            CameraRobot(id=1, x=float(rng.normal()), y=float(rng.normal()), phi=0.0)]))
    xs = [x for _, x, _, _ in est._cam]
    ys = [y for _, _, y, _ in est._cam]
    for t in [0.0, times[0], *rng.uniform(times[0], times[-1], 200), *times[5:8], times[-1], times[-1] + 1.0]:
        assert est.camera_position(float(t)) == (float(np.interp(t, times, xs)), float(np.interp(t, times, ys)))
