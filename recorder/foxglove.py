"""Derived Foxglove channels, so a recording opens in Foxglove with the robots in 3D.

From each wire message the recorder also writes (all JSON, with Foxglove's well-known
schema names, timestamps = simulation time):

- `NS/world/truth`   -> `/foxglove/tf` (`foxglove.FrameTransforms`, world -> robot_{id}/truth)
                        `/foxglove/scene` (`foxglove.SceneUpdate`: a box per robot, every
                        `scene_period` s of sim time and whenever the set of robots changes)
- `NS/robot/{id}/state` (v1: `pose`) -> `/foxglove/tf` (world -> robot_{id}/encoder) and
                        `/foxglove/robot_{id}/encoder_pose` (`foxglove.PoseInFrame`)
- `NS/camera/poses`  -> `/foxglove/tf` (world -> robot_{id}/camera) and
                        `/foxglove/robot_{id}/camera_pose` (`foxglove.PoseInFrame`)

The schemas are Foxglove's own (`foxglove_schemas/`, from @foxglove/schemas), and every
message below validates against them (tested). Pure functions, no zenoh.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import NamedTuple

import msgspec

from protocol.keys import Keys
from protocol.messages import CameraPoses, Message, Pose, State, Truth

WORLD_FRAME = "world"
TOPIC_TF = "/foxglove/tf"
TOPIC_SCENE = "/foxglove/scene"
PREFIX = "/foxglove/"

#: Robot body drawn in the scene: length (x, forward), width (y), height (z) [m].
BODY_SIZE = (0.25, 0.21, 0.08)
#: The box centre sits this far ahead of the axle midpoint (the centre of mass is d = 0.055 m
#: ahead of it; the caster further still), so the drawn body covers wheels and caster.
BODY_OFFSET_X = 0.04

# ---------------------------------------------------------------------------- schemas
#: Foxglove's official JSON Schemas, vendored from the npm package @foxglove/schemas 2.1.0
#: (MIT, see foxglove_schemas/LICENSE): the same definitions Foxglove itself validates
#: against, with their `required` lists, so the recording's channels say exactly what
#: Foxglove expects.
SCHEMA_DIR = Path(__file__).resolve().parent / "foxglove_schemas"
SCHEMAS: dict[str, dict] = {
    f"foxglove.{name}": json.loads((SCHEMA_DIR / f"{name}.json").read_text())
    for name in ("FrameTransforms", "PoseInFrame", "SceneUpdate")
}

# ---------------------------------------------------------------------------- helpers

#: Colours per robot id (matplotlib's tab10), the leader first.
PALETTE = [
    (0.122, 0.467, 0.706), (1.000, 0.498, 0.055), (0.173, 0.627, 0.173), (0.839, 0.153, 0.157),
    (0.580, 0.404, 0.741), (0.549, 0.337, 0.294), (0.890, 0.467, 0.761), (0.498, 0.498, 0.498),
    (0.737, 0.741, 0.133), (0.090, 0.745, 0.812),
]


def colour(rid: int, alpha: float = 1.0) -> dict:
    r, g, b = PALETTE[(int(rid) - 1) % len(PALETTE)]
    return {"r": r, "g": g, "b": b, "a": alpha}


def stamp(t: float) -> dict:
    """Foxglove time {sec, nsec} of a simulation time in seconds (clamped at 0)."""
    ns = max(0, int(round(t * 1e9)))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def yaw_quaternion(phi: float) -> dict:
    """Rotation about z by `phi` [rad] as a quaternion {x, y, z, w}."""
    return {"x": 0.0, "y": 0.0, "z": math.sin(phi / 2.0), "w": math.cos(phi / 2.0)}


def frame_id(rid: int, source: str) -> str:
    """Frame of robot `rid` as seen by `source` (truth, encoder, camera)."""
    return f"robot_{rid}/{source}"


def pose_topic(rid: int, source: str) -> str:
    return f"{PREFIX}robot_{rid}/{source}_pose"


def transform(t: float, child: str, x: float, y: float, phi: float) -> dict:
    return {"timestamp": stamp(t), "parent_frame_id": WORLD_FRAME, "child_frame_id": child,
            "translation": {"x": x, "y": y, "z": 0.0}, "rotation": yaw_quaternion(phi)}


def pose_in_frame(t: float, x: float, y: float, phi: float) -> dict:
    return {"timestamp": stamp(t), "frame_id": WORLD_FRAME,
            "pose": {"position": {"x": x, "y": y, "z": 0.0}, "orientation": yaw_quaternion(phi)}}


def robot_entity(t: float, rid: int, source: str, alpha: float, label: bool,
                 active: bool = True) -> dict:
    """A box (and optionally a label) locked to frame robot_{rid}/{source}."""
    col = colour(rid, alpha) if active else {"r": 0.4, "g": 0.4, "b": 0.4, "a": alpha}
    identity = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    cube = {"pose": {"position": {"x": BODY_OFFSET_X, "y": 0.0, "z": BODY_SIZE[2] / 2},
                     "orientation": identity},
            "size": {"x": BODY_SIZE[0], "y": BODY_SIZE[1], "z": BODY_SIZE[2]},
            "color": col}
    texts = []
    if label:
        texts.append({"pose": {"position": {"x": 0.0, "y": 0.0, "z": BODY_SIZE[2] + 0.06},
                               "orientation": identity},
                      "billboard": True, "font_size": 14.0, "scale_invariant": True,
                      "color": {"r": 1.0, "g": 1.0, "b": 1.0, "a": 1.0},
                      "text": str(rid) if active else f"{rid} (failed)"})
    return {"timestamp": stamp(t), "frame_id": frame_id(rid, source), "id": f"robot_{rid}/{source}",
            "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": True,
            "metadata": [{"key": "source", "value": source}],
            "arrows": [], "cubes": [cube], "spheres": [], "cylinders": [], "lines": [],
            "triangles": [], "texts": texts, "models": []}


class Derived(NamedTuple):
    topic: str
    schema_name: str
    data: bytes

    @property
    def schema(self) -> dict:
        return SCHEMAS[self.schema_name]


_enc = msgspec.json.Encoder()


#: The wire types the derived channels are made from.
DERIVED_FROM = (Truth, Pose, State, CameraPoses)


class FoxgloveDeriver:
    """Turns valid wire messages into Foxglove messages. Not thread-safe (call under a lock)."""

    def __init__(self, keys: Keys, scene_period: float = 0.1, encoder_ghosts: bool = True):
        self.keys = keys
        self.scene_period = scene_period
        self.encoder_ghosts = encoder_ghosts
        self._last_scene_t: float | None = None
        self._scene_state: tuple = ()
        self._encoder_ids: set[int] = set()

    def derive(self, key: str, msg: Message) -> list[Derived]:
        if isinstance(msg, Truth):
            return self._truth(msg)
        if isinstance(msg, (Pose, State)):  # v1 pose, or the pose inside a v2 state
            rid = Keys.robot_id(key)
            return self._pose(rid, msg) if rid is not None else []
        if isinstance(msg, CameraPoses):
            return self._camera(msg)
        return []

    def _truth(self, msg: Truth) -> list[Derived]:
        out = [Derived(TOPIC_TF, "foxglove.FrameTransforms", _enc.encode({"transforms": [
            transform(msg.t, frame_id(r.id, "truth"), r.x, r.y, r.phi) for r in msg.robots]}))]
        state = (tuple((r.id, r.active) for r in msg.robots), tuple(sorted(self._encoder_ids)))
        due = (self._last_scene_t is None or state != self._scene_state
               or msg.t - self._last_scene_t >= self.scene_period or msg.t < self._last_scene_t)
        if due and msg.robots:
            self._last_scene_t = msg.t
            self._scene_state = state
            entities = [robot_entity(msg.t, r.id, "truth", 1.0, True, r.active) for r in msg.robots]
            if self.encoder_ghosts:
                entities += [robot_entity(msg.t, rid, "encoder", 0.3, False) for rid in sorted(self._encoder_ids)]
            out.append(Derived(TOPIC_SCENE, "foxglove.SceneUpdate",
                               _enc.encode({"deletions": [], "entities": entities})))
        return out

    def _pose(self, rid: int, msg: Pose) -> list[Derived]:
        self._encoder_ids.add(rid)
        return [
            Derived(TOPIC_TF, "foxglove.FrameTransforms", _enc.encode(
                {"transforms": [transform(msg.t, frame_id(rid, "encoder"), msg.x, msg.y, msg.phi)]})),
            Derived(pose_topic(rid, "encoder"), "foxglove.PoseInFrame",
                    _enc.encode(pose_in_frame(msg.t, msg.x, msg.y, msg.phi))),
        ]

    def _camera(self, msg: CameraPoses) -> list[Derived]:
        if not msg.robots:
            return []
        t = msg.t_capture if msg.t_capture > 0 else msg.t  # the poses are of the capture instant
        out = [Derived(TOPIC_TF, "foxglove.FrameTransforms", _enc.encode({"transforms": [
            transform(t, frame_id(r.id, "camera"), r.x, r.y, r.phi) for r in msg.robots]}))]
        for r in msg.robots:
            out.append(Derived(pose_topic(r.id, "camera"), "foxglove.PoseInFrame",
                               _enc.encode(pose_in_frame(t, r.x, r.y, r.phi))))
        return out
