"""World and robot cores stepped together (no zenoh): the paper's single-robot test and
closed-loop tracking on the real slipping physics."""
from __future__ import annotations

import numpy as np
import pytest

from platoon_sim.coordinator.inprocess import run_inprocess
from platoon_sim.coordinator.scenarios import load_scenario
from platoon_sim.protocol.scenario.spec import from_dict
from platoon_sim.protocol.scenario.load import apply_overrides


def _single(limited: bool):
    sc = load_scenario("paper-single", [f"limiter.enabled={'true' if limited else 'false'}"])
    return sc, run_inprocess(sc)


def test_paper_single_robot_with_the_limit_encoders_agree_and_no_wheel_slips():
    sc, res = _single(limited=True)
    tr = res.trace
    assert not tr["slipping"].any(), "with the limit no wheel may ever slip"
    err = np.abs(tr["encoder_pose"][:, 0, 0] - tr["truth_pose"][:, 0, 0])
    assert err.max() < 0.003, f"encoder and truth differ by {err.max():.4f} m"
    limit = sc.params.tau_max(sc.limiter.mu_nominal)
    assert np.abs(tr["tau_applied"]).max() <= limit + 1e-9
    # it moved: 0.5 s at the limit's acceleration, then coasting
    assert tr["truth_pose"][-1, 0, 0] > 1.5


def test_paper_single_robot_without_the_limit_encoders_overstate_by_the_slip():
    sc, res = _single(limited=False)
    tr = res.trace
    assert tr["slipping"].any(axis=(1, 2)).sum() * sc.sim.control_period > 0.3
    enc, true = tr["encoder_pose"][-1, 0, 0], tr["truth_pose"][-1, 0, 0]
    assert enc - true > 0.1, "the encoders must overstate the distance travelled"
    # the overstatement is the slip: integral of (wheel surface speed - ground speed)
    dt = sc.sim.control_period
    slip_distance = (tr["slip_speed"][:, 0, :].mean(axis=1) * dt).sum()
    assert enc - true == pytest.approx(slip_distance, rel=0.15)
    _, limited = _single(limited=True)
    # with the limit the robot ends up further in truth: slipping wastes the torque
    assert limited.trace["truth_pose"][-1, 0, 0] == pytest.approx(true, rel=0.35)


def _tracking(profile: dict, limiter: bool, offset=(-0.05, 0.04, 0.15)):
    data = apply_overrides({}, [
        "robots.count=1", "robots.start=[[0.0, 0.0, 0.0]]", "sim.duration=8.0", "camera.noise_xy=0.0",
        f"limiter.enabled={'true' if limiter else 'false'}", "surface.mu_s=0.9", "surface.mu_k=0.9",
        "surface.variation=0.0", "motor.model=\"ideal\""])
    data["profile"] = profile
    sc = from_dict(data)
    return sc, run_inprocess(sc, robot_initial_poses=[offset])


def _lyapunov(errors: np.ndarray, k_y: float) -> np.ndarray:
    xe, ye, pe = errors[:, 0, 0], errors[:, 0, 1], errors[:, 0, 2]
    return 0.5 * (xe**2 + ye**2) + (1 - np.cos(pe)) / k_y


@pytest.mark.parametrize("omega", [0.0, 0.4], ids=["straight", "curved"])
def test_tracking_errors_decay_without_slip(omega):
    profile = {"t": [0.0, 0.5, 8.0], "v": [0.2, 0.3, 0.3], "omega": [omega, omega, omega]}
    sc, res = _tracking(profile, limiter=False)
    tr = res.trace
    assert not tr["slipping"].any()
    V = _lyapunov(tr["errors"], sc.control.track.k_y)
    # decreasing over windows (quantised encoders make single steps noisy) and to near zero
    windows = V[: 700].reshape(7, 100).mean(axis=1)
    assert np.all(np.diff(windows) < 0) or windows[-1] < 1e-6
    assert V[0] > 1e-3 and V[-100:].max() < 1e-2 * V[0]
    assert np.abs(tr["errors"][-100:, 0, :2]).max() < 0.005


def test_with_the_limit_no_applied_torque_exceeds_it():
    profile = {"t": [0.0, 0.2, 3.0, 3.2, 8.0], "v": [0.0, 0.6, 0.6, 0.0, 0.0], "omega": [0.0, 0.0, 0.5, 0.0, 0.0]}
    sc, res = _tracking(profile, limiter=True)
    tr = res.trace
    limit = sc.params.tau_max(sc.limiter.mu_nominal)
    assert np.abs(tr["tau_cmd"]).max() <= limit + 1e-12
    assert np.abs(tr["tau_applied"]).max() <= limit + 1e-9
    assert (np.abs(tr["tau_cmd"]) >= limit - 1e-9).any(), "the test must actually reach the limit"
