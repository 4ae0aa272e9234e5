"""What a test sees of a run while it goes: every message under the run's namespace, kept by
key, with a wait for one that satisfies a predicate (as launch_testing's waits do for ROS 2
nodes). Used by `coordinator.harness.Handle` (`handle.messages(key)`, `handle.wait_for(...)`).
"""
from __future__ import annotations

import json
import threading
import time
from typing import Any, Callable

import zenoh


class MessageLog:
    """Every sample on `NS/**` seen by a zenoh session, in arrival order, decoded on demand."""

    def __init__(self, session: zenoh.Session, namespace: str):
        self.namespace = namespace
        self._samples: list[tuple[str, bytes]] = []
        self._changed = threading.Condition()
        self._sub = session.declare_subscriber(f"{namespace}/**", self._on)

    def _on(self, sample) -> None:
        with self._changed:
            self._samples.append((str(sample.key_expr), sample.payload.to_bytes()))
            self._changed.notify_all()

    def _full(self, key: str) -> zenoh.KeyExpr:
        """`robot/2/state` (under the namespace) or a full key; wildcards (`robot/*/state`) allowed."""
        key = key.strip("/")
        return zenoh.KeyExpr(key if key.startswith(self.namespace + "/") else f"{self.namespace}/{key}")

    def messages(self, key: str, start: int = 0) -> list[Any]:
        """The messages on `key` so far (JSON decoded; bytes when a payload is not JSON)."""
        want = self._full(key)
        with self._changed:
            samples = self._samples[start:]
        return [_decode(data) for k, data in samples if want.intersects(zenoh.KeyExpr(k))]

    def wait_for(self, key: str, predicate: Callable[[Any], bool] | None = None, timeout: float = 30.0) -> Any:
        """The first message on `key` (since the run started) for which `predicate` is true,
        waiting up to `timeout` s; None when none came in time."""
        want, seen = self._full(key), 0
        deadline = time.monotonic() + timeout
        while True:
            with self._changed:
                new, seen = self._samples[seen:], len(self._samples)
            for k, data in new:
                if want.intersects(zenoh.KeyExpr(k)):
                    msg = _decode(data)
                    if predicate is None or predicate(msg):
                        return msg
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            with self._changed:
                if len(self._samples) == seen:
                    self._changed.wait(min(left, 0.2))

    def close(self) -> None:
        try:
            self._sub.undeclare()
        except Exception:  # the session may be closing
            pass


def _decode(data: bytes) -> Any:
    try:
        return json.loads(data)
    except (ValueError, UnicodeDecodeError):
        return data
