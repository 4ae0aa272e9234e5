"""One robot's process: wires `robot_agent.core.RobotCore` to the bus.

Lockstep rule (DESIGN.md section 4): the command for step k is computed from the sensors
of step k, the ring neighbour's pose of step k-1 (waited for by step number) and every
camera frame the world published before those sensors, so the run is deterministic.
"""
from __future__ import annotations

import logging
import threading
import time

import zenoh

from protocol import codec
from protocol.bus import BusOptions, Node, StopFlag
from protocol.messages import CameraPoses, Control, Pose, Sensors
from protocol.scenario import Scenario, ScenarioError, expected_processes, from_json
from robot_agent.core import RobotCore

log = logging.getLogger("platoon.robot")


class RobotProcess:
    def __init__(self, node: Node, scenario: Scenario, rid: int, stop: StopFlag):
        self.node = node
        self.sc = scenario
        self.rid = rid
        self.stop = stop
        self.core = RobotCore(scenario, rid)
        self.nid = self.core.neighbour_id
        self.cond = threading.Condition()
        self.sensors: dict[int, Sensors] = {}
        self.neighbour_poses: dict[int, Pose] = {}
        self.camera: list[CameraPoses] = []
        self.camera_seen = -1
        self.next_step = 0
        self.neighbour_alive = self.nid is not None
        self.neighbour_lost_reported = False
        self.lockstep = scenario.sim.mode == "lockstep"
        k = node.keys
        self.pub_pose = node.publisher(k.pose(rid))
        self.pub_status = node.publisher(k.status(rid))
        self.pub_cmd = node.publisher(k.cmd(rid))
        node.subscribe(k.sensors(rid), Sensors, self.on_sensors)
        node.subscribe(k.camera, CameraPoses, self.on_camera)
        node.subscribe(k.control, Control, self.on_control)
        self._alive_sub = None
        if self.nid is not None:
            node.subscribe(k.pose(self.nid), Pose, self.on_neighbour)
            self._alive_sub = node.session.liveliness().declare_subscriber(
                k.alive("robot", self.nid), self.on_neighbour_alive)

    # ------------------------------------------------------------------ inputs
    def on_sensors(self, msg: Sensors, key: str) -> None:
        with self.cond:
            if msg.step < self.next_step or msg.step in self.sensors:
                self.node.reject(key, f"sensors for step {msg.step} out of order (expected {self.next_step})")
                return
            self.sensors[msg.step] = msg
            self.cond.notify_all()

    def on_neighbour(self, msg: Pose, key: str) -> None:
        with self.cond:
            self.neighbour_poses[msg.step] = msg
            self.neighbour_alive = True
            self.cond.notify_all()

    def on_camera(self, msg: CameraPoses, key: str) -> None:
        with self.cond:
            if msg.frame > self.camera_seen:
                self.camera.append(msg)
                self.camera_seen = msg.frame
                self.cond.notify_all()

    def on_control(self, msg: Control, key: str) -> None:
        if msg.command == "stop":
            self.stop.set()
            with self.cond:
                self.cond.notify_all()

    def on_neighbour_alive(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            with self.cond:
                self.neighbour_alive = False
                self.cond.notify_all()

    # ------------------------------------------------------------------ the step
    def _wait(self, ready, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while not ready():
            remaining = deadline - time.monotonic()
            if remaining <= 0 or self.stop:
                return False
            self.cond.wait(min(remaining, 0.1))
        return True

    def take_step(self) -> tuple[Sensors, Pose | None, list[CameraPoses]] | None:
        """Wait for the next step's inputs; None when stopping."""
        with self.cond:
            while not self.stop:
                if self.next_step in self.sensors:
                    break
                if not self.lockstep and self.sensors:
                    self.next_step = max(self.sensors)  # real time: the newest sensors win
                    break
                self.cond.wait(0.1)
            if self.stop:
                return None
            k = self.next_step
            sensors = self.sensors.pop(k)
            for old in [s for s in self.sensors if s < k]:
                del self.sensors[old]
            # camera frames the world published before these sensors (bounded wait)
            if sensors.camera_frame >= 0:
                self._wait(lambda: self.camera_seen >= sensors.camera_frame, 1.0)
            frames = [f for f in self.camera if f.frame <= sensors.camera_frame] if self.lockstep else self.camera
            self.camera = [f for f in self.camera if f not in frames]
            neighbour = None
            if self.core.needs_neighbour(k):
                if self.lockstep:
                    got = self._wait(lambda: (k - 1) in self.neighbour_poses or not self.neighbour_alive,
                                     self.sc.sim.neighbour_timeout)
                    neighbour = self.neighbour_poses.get(k - 1) if got else None
                elif self.neighbour_poses:
                    neighbour = self.neighbour_poses[max(self.neighbour_poses)]
                if neighbour is None and not self.neighbour_lost_reported:
                    self.neighbour_lost_reported = True
                    self.node.event("warning", "neighbour_lost",
                                    f"robot {self.rid} lost its neighbour robot {self.nid} at step {k}; "
                                    "tracking the last pose it had", robot=self.rid, step=k)
            for old in [s for s in self.neighbour_poses if s < k - 1]:
                del self.neighbour_poses[old]
            self.next_step = k + 1
            return sensors, neighbour, frames

    def run(self) -> int:
        while not self.stop:
            got = self.take_step()
            if got is None:
                break
            sensors, neighbour, frames = got
            for frame in frames:
                self.core.on_camera(frame)
            self.node.sim_time = sensors.t
            out = self.core.step(sensors, neighbour)
            self.pub_pose.put(codec.encode(out.pose))
            self.pub_status.put(codec.encode(out.status))
            self.pub_cmd.put(codec.encode(out.cmd))
        return 0

    def close(self) -> None:
        if self._alive_sub is not None:
            try:
                self._alive_sub.undeclare()
            except Exception:
                pass


def run(args) -> int:
    logging.basicConfig(level=logging.INFO, format=f"%(asctime)s robot {args.id} %(levelname)s %(message)s")
    stop = StopFlag()
    node = Node(BusOptions.from_args(args), "robot", args.id)
    proc = None
    try:
        try:
            scenario = from_json(node.fetch_config(stop=stop))
        except (TimeoutError, ScenarioError) as exc:
            log.error("%s", exc)
            return 2
        if not 1 <= args.id <= scenario.robots.count:
            log.error("robot id %d is not in this scenario (robots are 1..%d)", args.id, scenario.robots.count)
            return 2
        proc = RobotProcess(node, scenario, args.id, stop)
        node.announce()
        missing = node.ready(expected_processes(scenario), stop=stop)
        if missing:
            log.warning("still not seeing %s; starting anyway", ", ".join(missing))
        return proc.run()
    finally:
        if proc is not None:
            proc.close()
        node.close()
