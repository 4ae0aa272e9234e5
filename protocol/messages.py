"""Message structs of the wire contract (DESIGN.md section 3).

Field names are public: add fields freely, never rename. Every struct checks on decode
that its numbers are finite, so a NaN or infinity never reaches the physics.
"""
from __future__ import annotations

import math
from typing import Literal

import msgspec


def _check_finite(obj: msgspec.Struct) -> None:
    """Reject non-finite floats anywhere in a flat struct, naming the field."""
    for name in obj.__struct_fields__:
        value = getattr(obj, name)
        if type(value) is float and not math.isfinite(value):
            raise ValueError(f"field `{name}` is not a finite number ({value!r})")


class Message(msgspec.Struct, kw_only=True):
    """Base of every message: finite numbers only."""

    def __post_init__(self) -> None:
        _check_finite(self)


class Clock(Message):
    step: int
    t: float


class Sensors(Message):
    step: int
    t: float
    wheel_angle_r: float
    wheel_angle_l: float
    camera_frame: int = -1  # newest camera frame published before these sensors (lockstep ordering)


class Cmd(Message):
    step: int
    t: float
    tau_r: float
    tau_l: float


class Pose(Message):
    step: int
    t: float
    x: float
    y: float
    phi: float
    v: float
    omega: float


class Status(Message):
    step: int
    t: float
    tau_r_raw: float
    tau_l_raw: float
    tau_limit: float
    saturated_r: bool
    saturated_l: bool
    encoder_r: int
    encoder_l: int
    x_e: float
    y_e: float
    phi_e: float
    mu_estimate: float
    x_ref: float = 0.0
    y_ref: float = 0.0
    phi_ref: float = 0.0
    neighbour_lost: bool = False


class WheelTruth(Message):
    side: Literal["right", "left"]
    angle: float
    rate: float
    torque: float
    force_long: float
    force_lat: float
    normal: float
    slip_speed: float
    slipping: bool
    mu: float = 0.0


class RobotTruth(Message):
    id: int
    x: float
    y: float
    phi: float
    v: float
    omega: float
    wheels: list[WheelTruth]
    active: bool = True


class Truth(Message):
    step: int
    t: float
    robots: list[RobotTruth]


class CameraRobot(Message):
    id: int
    x: float
    y: float
    phi: float


class CameraPoses(Message):
    t: float
    frame: int
    robots: list[CameraRobot]
    t_capture: float = 0.0


class Control(Message):
    command: Literal["start", "pause", "resume", "stop"]
    t: float


class Event(Message):
    t: float
    source: str
    level: Literal["debug", "info", "warning", "error"]
    kind: str
    message: str
    robot: int = 0
    step: int = -1


#: key-expression suffix pattern -> message type, used by the recorder for schemas.
MESSAGE_TYPES: dict[str, type[Message]] = {
    "sim/clock": Clock,
    "robot/*/sensors": Sensors,
    "robot/*/cmd": Cmd,
    "robot/*/pose": Pose,
    "robot/*/status": Status,
    "world/truth": Truth,
    "camera/poses": CameraPoses,
    "sim/control": Control,
    "events": Event,
}
