"""A viewer started before `platoon replay` loses nothing: the player waits (up to `--wait`,
default 5 s) for zenoh's matching status of its publishers, not a fixed second, so a
subscriber still in its connection retry when the replay starts gets every message."""
from __future__ import annotations

import threading
import time

import pytest

from platoon_sim.recorder.channels import is_internal
from platoon_sim.recorder.read import reader
from tests.helpers.processes import endpoint, free_port, open_session, run_module, wait_for
from tests.helpers.recordings import make_replay_recording

pytestmark = pytest.mark.integration


class Waiting:
    """A subscriber to `**` that connects to an endpoint nobody listens on yet (zenoh retries)."""

    def __init__(self, ep: str):
        self.got: list[str] = []
        self._lock = threading.Lock()
        self.session = open_session(connect=[ep])
        self.sub = self.session.declare_subscriber("**", self._on)

    def _on(self, sample) -> None:
        key = str(sample.key_expr)
        if not key.endswith("/replay/status"):
            with self._lock:
                self.got.append(key)

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


def test_a_subscriber_waiting_before_the_replay_gets_every_message(tmp_path):
    recording = make_replay_recording(tmp_path / "rec.mcap")
    expected = [t for t, _, _, _ in reader.iter_messages(recording) if not is_internal(t)]
    ep = endpoint(free_port())
    viewer = Waiting(ep)  # started first: its first connection attempt fails, it retries
    try:
        time.sleep(0.2)
        r = run_module("platoon_sim.coordinator.cli", "replay", str(recording), "--listen", ep, "--rate", "max",
                       "--quiet", timeout=30)  # the default --wait
        assert r.returncode == 0, r.stderr
        assert wait_for(lambda: len(viewer.got) >= len(expected), timeout=5)
        time.sleep(0.1)
        assert viewer.got == expected, f"{len(viewer.got)} of {len(expected)} arrived"
    finally:
        viewer.close()


def test_wait_defaults_to_five_seconds():
    import argparse

    from platoon_sim.recorder.replay.command import add_arguments

    p = argparse.ArgumentParser()
    add_arguments(p)
    assert p.parse_args(["x.mcap"]).wait == 5.0 and p.parse_args(["x.mcap", "--wait", "0"]).wait == 0.0
