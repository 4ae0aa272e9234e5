"""Key expressions of the wire contract, built under a namespace."""
from __future__ import annotations

DEFAULT_NAMESPACE = "platoon"


class Keys:
    """All key expressions for one namespace `ns` (DESIGN.md section 3)."""

    def __init__(self, ns: str = DEFAULT_NAMESPACE):
        self.ns = ns.strip("/")
        self.clock = f"{self.ns}/sim/clock"
        self.control = f"{self.ns}/sim/control"
        self.config = f"{self.ns}/config"
        self.events = f"{self.ns}/events"
        self.truth = f"{self.ns}/world/truth"
        self.camera = f"{self.ns}/camera/poses"
        self.all = f"{self.ns}/**"
        self.alive_all = f"{self.ns}/alive/**"
        self.ready_all = f"{self.ns}/ready/**"

    def sensors(self, rid: int | str) -> str:
        return f"{self.ns}/robot/{rid}/sensors"

    def cmd(self, rid: int | str) -> str:
        return f"{self.ns}/robot/{rid}/cmd"

    def pose(self, rid: int | str) -> str:
        return f"{self.ns}/robot/{rid}/pose"

    def status(self, rid: int | str) -> str:
        return f"{self.ns}/robot/{rid}/status"

    def alive(self, role: str, rid: int | str = 0) -> str:
        return f"{self.ns}/alive/{role}/{rid}"

    def ready(self, role: str, rid: int | str = 0) -> str:
        """Liveliness token of a process that sees every peer it talks to (start gate)."""
        return f"{self.ns}/ready/{role}/{rid}"

    def relative(self, key: str) -> str:
        """The part of `key` after the namespace (e.g. `robot/2/pose`)."""
        prefix = self.ns + "/"
        return key[len(prefix):] if key.startswith(prefix) else key

    @staticmethod
    def robot_id(key: str) -> int | None:
        """Robot id in a `.../robot/{id}/...` key, or None."""
        parts = key.split("/")
        for i, part in enumerate(parts[:-1]):
            if part == "robot":
                try:
                    return int(parts[i + 1])
                except ValueError:
                    return None
        return None
