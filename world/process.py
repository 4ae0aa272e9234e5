"""The world process: steps the true dynamics of every robot and plays the overhead camera.

Thin shell around `world.dynamics.WorldCore` and `world.camera.Camera`: it owns the
clock, publishes sensors/truth/camera, collects the robots' torque commands and
declares a robot failed when its liveliness token goes or it misses the lockstep timeout.
"""
from __future__ import annotations

import logging
import threading
import time

import numpy as np
import zenoh

from protocol import codec
from protocol.bus import BusOptions, Node, StopFlag
from protocol.messages import CameraPoses, Clock, Cmd, Control, Sensors
from protocol.scenario import Scenario, ScenarioError, expected_processes, from_json
from world.camera import Camera
from world.dynamics import WorldCore
from world.truth import camera_message, truth_message

log = logging.getLogger("platoon.world")
MAX_ABS_TORQUE = 10.0  # N m; a command beyond this is not a real motor command: rejected


class WorldProcess:
    def __init__(self, node: Node, scenario: Scenario, stop: StopFlag):
        self.node = node
        self.sc = scenario
        self.stop = stop
        self.n = scenario.robots.count
        self.ids = list(range(1, self.n + 1))
        self.core = WorldCore(scenario.params, scenario, np.array(scenario.robots.start_poses(), dtype=float))
        self.camera = Camera(scenario.camera, scenario.sim.seed, self.n)
        self.dt = scenario.sim.control_period
        self.active = np.ones(self.n, dtype=bool)
        self.tau = np.zeros((self.n, 2))
        self.answered = np.zeros(self.n, dtype=bool)
        self.step = 0
        self.camera_frame = -1
        self.deadline_misses = 0
        self.cond = threading.Condition()
        self.started = threading.Event()
        self.paused = False
        self.stopped_by_control = threading.Event()
        self.failed: dict[int, str] = {}
        k = node.keys
        self.pub_clock = node.publisher(k.clock)
        self.pub_truth = node.publisher(k.truth)
        self.pub_camera = node.publisher(k.camera)
        self.pub_sensors = [node.publisher(k.sensors(i)) for i in self.ids]
        node.subscribe(f"{k.ns}/robot/*/cmd", Cmd, self.on_cmd)
        node.subscribe(k.control, Control, self.on_control)
        self._alive_sub = node.session.liveliness().declare_subscriber(f"{k.ns}/alive/robot/*", self.on_alive)

    # ------------------------------------------------------------------ inputs
    def on_cmd(self, msg: Cmd, key: str) -> None:
        rid = self.node.keys.robot_id(key)
        if rid is None or not 1 <= rid <= self.n:
            self.node.reject(key, f"no robot {rid} in this run (robots are 1..{self.n})")
            return
        if abs(msg.tau_r) > MAX_ABS_TORQUE or abs(msg.tau_l) > MAX_ABS_TORQUE:
            self.node.reject(key, f"torque out of range (|tau| > {MAX_ABS_TORQUE} N m)")
            return
        i = rid - 1
        with self.cond:
            if self.sc.sim.mode == "lockstep" and msg.step != self.step:
                return  # a late answer to a step already integrated (after a timeout): ignored
            self.tau[i] = (msg.tau_r, msg.tau_l)
            self.answered[i] = True
            self.cond.notify_all()

    def on_control(self, msg: Control, key: str) -> None:
        with self.cond:
            if msg.command == "start":
                self.started.set()
            elif msg.command == "pause":
                self.paused = True
            elif msg.command == "resume":
                self.paused = False
            elif msg.command == "stop":
                self.stopped_by_control.set()
                self.stop.set()
            self.cond.notify_all()

    def on_alive(self, sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.DELETE:
            return
        rid = self.node.keys.robot_id(str(sample.key_expr).replace("/alive/robot/", "/robot/"))
        if rid is not None and 1 <= rid <= self.n:
            self.fail(rid, "its liveliness token disappeared (process gone)")

    def fail(self, rid: int, why: str) -> None:
        with self.cond:
            if not self.active[rid - 1] or self.step >= self.sc.sim.steps or self.stop:
                return  # already failed, or the run is over and robots are leaving
            self.active[rid - 1] = False
            self.tau[rid - 1] = 0.0
            self.failed[rid] = why
            self.cond.notify_all()
        self.node.event("error", "robot_failed", f"robot {rid} failed at step {self.step} "
                        f"(t={self.step * self.dt:.2f} s): {why}; the world stops driving its wheels",
                        robot=rid, step=self.step)
        if self.sc.sim.on_robot_failure == "abort":
            self.node.event("error", "run_aborted", f"scenario says abort on robot failure (robot {rid})")
            self.stop.set()

    # ------------------------------------------------------------------ outputs
    def publish_state(self) -> None:
        t = self.step * self.dt
        self.node.sim_time = t
        self.pub_clock.put(codec.encode(Clock(step=self.step, t=t)))
        self.pub_truth.put(codec.encode(truth_message(self.core, self.step, t, self.ids, self.active)))
        for frame, t_capture, poses in self.camera.poll(t, self.core.axle_pose()):
            self.camera_frame = frame
            self.pub_camera.put(codec.encode(camera_message(frame, t, t_capture, self.ids, poses)))

    def publish_sensors(self) -> None:
        t = self.step * self.dt
        angles = self.core.wheel_angle
        for i in range(self.n):
            if self.active[i]:
                msg = Sensors(step=self.step, t=t, wheel_angle_r=float(angles[i, 0]),
                              wheel_angle_l=float(angles[i, 1]), camera_frame=self.camera_frame)
                self.pub_sensors[i].put(codec.encode(msg))

    # ------------------------------------------------------------------ loops
    def wait_start(self) -> bool:
        while not self.stop:
            if self.started.wait(0.1):
                return True
        return False

    def wait_commands(self) -> None:
        """Lockstep: wait until every live robot answered this step, failing the silent ones."""
        deadline = time.monotonic() + self.sc.sim.lockstep_timeout
        with self.cond:
            while not self.stop:
                missing = self.active & ~self.answered
                if not missing.any() and not self.paused:
                    return
                remaining = deadline - time.monotonic()
                if remaining <= 0 and not self.paused:
                    break
                self.cond.wait(min(0.05, max(remaining, 0.001)))
        if self.stop:
            return
        for i in np.flatnonzero(self.active & ~self.answered):
            self.fail(int(i) + 1, f"no command for step {self.step} within the lockstep timeout "
                                  f"({self.sc.sim.lockstep_timeout:g} s)")

    def run_lockstep(self, steps: int) -> None:
        while self.step < steps and not self.stop:
            with self.cond:
                self.answered[:] = False
            self.publish_state()
            self.publish_sensors()
            self.wait_commands()
            if self.stop:
                return
            with self.cond:
                tau = np.where(self.active[:, None], self.tau, 0.0)
            self.core.step(tau, self.active)
            self.step += 1

    def run_realtime(self, steps: int) -> None:
        """Paced by the wall clock; the last command received is held (zero-order hold)."""
        t0 = time.monotonic()
        while self.step < steps and not self.stop:
            with self.cond:
                late = self.active & ~self.answered
                if self.step > 0 and late.any():
                    self.deadline_misses += int(late.sum())
                self.answered[:] = False
            self.publish_state()
            self.publish_sensors()
            next_tick = t0 + (self.step + 1) * self.dt
            while not self.stop:
                remaining = next_tick - time.monotonic()
                if remaining <= 0:
                    break
                time.sleep(min(remaining, 0.005))
            while self.paused and not self.stop:
                time.sleep(0.01)
                t0 = time.monotonic() - (self.step + 1) * self.dt
            with self.cond:
                tau = np.where(self.active[:, None], self.tau, 0.0)
            self.core.step(tau, self.active)
            self.step += 1

    def run(self) -> int:
        if not self.wait_start():
            return 0
        steps = self.sc.sim.steps
        self.node.event("info", "run_started", f"world running {self.n} robot(s), {steps} steps, "
                        f"{self.sc.sim.mode} mode")
        if self.sc.sim.mode == "lockstep":
            self.run_lockstep(steps)
        else:
            self.run_realtime(steps)
        if self.step >= steps:
            self.publish_state()  # the final state, step == steps
            self.node.event("info", "run_complete",
                            f"world finished {steps} steps; deadline misses: {self.deadline_misses}; "
                            f"failed robots: {sorted(self.failed) or 'none'}", step=self.step)
            # wait for the coordinator's stop so nothing is cut before the recorder has it
            self.stopped_by_control.wait(30.0)
        return 0

    def close(self) -> None:
        try:
            self._alive_sub.undeclare()
        except Exception:
            pass


def run(args) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s world %(levelname)s %(message)s")
    stop = StopFlag()
    node = Node(BusOptions.from_args(args), "world")
    proc = None
    try:
        try:
            scenario = from_json(node.fetch_config(stop=stop))
        except (TimeoutError, ScenarioError) as exc:
            log.error("%s", exc)
            return 2
        proc = WorldProcess(node, scenario, stop)
        node.announce()
        missing = node.ready(expected_processes(scenario), stop=stop)
        if missing:
            log.warning("still not seeing %s; starting anyway", ", ".join(missing))
        return proc.run()
    finally:
        if proc is not None:
            proc.close()
        node.close()
