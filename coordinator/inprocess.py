"""The in-process loop: the same world and robot cores stepped together without zenoh.

Same lockstep semantics as the distributed run (sensors of step k, the neighbour's pose
of step k-1, camera frames published before the sensors), so it is the fast path for
sweeps and tests of the cores; the distributed run is the product.

Faults come from `protocol.faults` as in the distributed run: a robot that is killed,
stalled or without a link is not stepped; the world fails it at the first step it does
not answer (inactive; braked or coasting per `sim.failed_robot`, by the same function
as the world process's) and its follower loses its pose. A stalled robot or one whose link comes back rejoins
at the current step.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from platoon_sim.protocol.scenario.faults import FaultSchedule
from platoon_sim.protocol.wire.messages import CameraPoses, Sensors
from platoon_sim.protocol.scenario.spec import Scenario
from platoon_sim.analysis.summary import RunSummary
from platoon_sim.robot_agent.core import RobotCore
from platoon_sim.world.camera import Camera
from platoon_sim.world.dynamics import WorldCore
from platoon_sim.world.motor import failed_robot_torques
from platoon_sim.world.truth import camera_message, truth_message


@dataclass
class Trace:
    """Per-step arrays of a run, for tests and plots (index: step, robot[, wheel])."""

    t: list[float] = field(default_factory=list)
    truth_pose: list[np.ndarray] = field(default_factory=list)
    encoder_pose: list[np.ndarray] = field(default_factory=list)
    tau_applied: list[np.ndarray] = field(default_factory=list)  # motor output (world)
    tau_cmd: list[np.ndarray] = field(default_factory=list)  # after the limiter (robot)
    tau_limit: list[np.ndarray] = field(default_factory=list)
    slipping: list[np.ndarray] = field(default_factory=list)
    slip_speed: list[np.ndarray] = field(default_factory=list)
    mu_estimate: list[np.ndarray] = field(default_factory=list)
    errors: list[np.ndarray] = field(default_factory=list)  # x_e, y_e, phi_e

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v) for k, v in self.__dict__.items()}


@dataclass
class InProcessResult:
    summary: RunSummary
    trace: dict[str, np.ndarray]
    world: WorldCore
    robots: list[RobotCore]
    events: list[tuple[int, str, int, str]] = field(default_factory=list)  # (step, kind, robot, why)
    observations: list = field(default_factory=list)  # FrictionObservation of estimator.shared_map, in order


def run_inprocess(sc: Scenario, steps: int | None = None, trace: bool = True,
                  robot_initial_poses: list | None = None) -> InProcessResult:
    """Step world and robots together; `robot_initial_poses` starts the robots' odometry
    elsewhere than the world's start poses (an initial tracking error)."""
    n = sc.robots.count
    ids = list(range(1, n + 1))
    world = WorldCore(sc.params, sc, np.array(sc.robots.start_poses(), dtype=float))
    camera = Camera(sc.camera, sc.sim.seed, n)
    robots = [RobotCore(sc, rid, initial_pose=None if robot_initial_poses is None else robot_initial_poses[rid - 1])
              for rid in ids]
    summary = RunSummary.for_scenario(sc)
    tr = Trace()
    dt = sc.sim.control_period
    steps = sc.sim.steps if steps is None else steps
    faults = FaultSchedule.of(sc)
    events: list[tuple[int, str, int, str]] = []
    observations: list = []
    active = np.ones(n, dtype=bool)
    held: list[list[CameraPoses]] = [[] for _ in ids]  # frames not yet handed to each robot
    poses_prev: list = [None] * n
    camera_frame = -1
    tau = np.zeros((n, 2))
    for k in range(steps + 1):
        t = k * dt
        silent = [faults.silent(rid, t) for rid in ids]
        summary.on_truth(truth_message(world, k, t, ids, active))
        for frame, t_capture, noisy in camera.poll(t, world.axle_pose()):
            camera_frame = frame
            msg = camera_message(frame, t, t_capture, ids, noisy)
            summary.on_camera(msg)
            for i, r in enumerate(robots):
                if silent[i] in (None, "stall"):  # a stalled robot finds them waiting when it resumes
                    held[i].append(msg)
        for i, r in enumerate(robots):
            if silent[i] is None:
                for msg in held[i]:
                    r.on_camera(msg)
                held[i].clear()
        if k == steps:
            break
        angles = world.wheel_angle
        poses_now = []
        limits = np.zeros(n)
        status_err = np.zeros((n, 3))
        mu = np.zeros(n)
        for i, r in enumerate(robots):
            why = silent[i]
            if why is not None:  # no command for step k: the world fails the robot
                if active[i]:
                    active[i] = False
                    summary.on_event("robot_failed", r.robot_id)
                    events.append((k, "robot_failed", r.robot_id, why))
                poses_now.append(None)
                status_err[i] = np.nan
                mu[i] = np.nan
                continue
            if not active[i]:  # back after a stall or a link loss
                active[i] = True
                summary.on_event("robot_rejoined", r.robot_id)
                events.append((k, "robot_rejoined", r.robot_id, ""))
            s = Sensors(step=k, t=t, wheel_angle_r=float(angles[i, 0]), wheel_angle_l=float(angles[i, 1]),
                        camera_frame=camera_frame)
            nb = None
            if r.needs_neighbour(k) and r.neighbour_id is not None:
                nb = poses_prev[r.neighbour_id - 1]
            out = r.step(s, nb)
            for note in r.take_notices():  # what the robot's shell would publish as events
                events.append((k, note.kind, r.robot_id, note.message))
                summary.on_event(note.kind, r.robot_id)
            st = out.state  # what the robot would publish: cmd, pose and status in one
            tau[i] = (st.tau_r, st.tau_l)
            poses_now.append(st)
            summary.on_pose(i + 1, st)
            summary.on_status(i + 1, st)
            limits[i] = st.tau_limit
            status_err[i] = (st.x_e, st.y_e, st.phi_e)
            mu[i] = st.mu_estimate
        poses_prev = poses_now
        for r in robots:  # estimator.shared_map: what the robot would publish, to every other robot
            for obs in r.take_observations():
                observations.append(obs)
                for other in robots:
                    other.on_friction(obs)
        truth_before = world.axle_pose().copy() if trace else None
        world.step(*failed_robot_torques(tau, active, world.wheel_rate, sc.params, sc.sim.failed_robot))
        if trace:
            tr.t.append(t)
            tr.truth_pose.append(truth_before)
            tr.encoder_pose.append(np.array([[p.x, p.y, p.phi] if p is not None else [np.nan] * 3
                                             for p in poses_now]))
            tr.tau_applied.append(np.asarray(world.wheels["torque"]).copy())
            tr.tau_cmd.append(tau.copy())
            tr.tau_limit.append(limits)
            tr.slipping.append(np.asarray(world.wheels["slipping"]).copy())
            tr.slip_speed.append(np.asarray(world.wheels["slip_speed"]).copy())
            tr.mu_estimate.append(mu)
            tr.errors.append(status_err)
    return InProcessResult(summary, tr.arrays(), world, robots, events, observations)
