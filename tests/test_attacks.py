"""An outsider with a plain zenoh client in an open run: deeply nested messages, forged
ends of the run, forged failures and sequence numbers. None may crash a process, change
the truth or make the end of the run say something untrue."""
from __future__ import annotations

import json
import time

import pytest
import zenoh

from protocol.bus import BusOptions
from tests.runtime_helpers import Run, read_mcap

pytestmark = pytest.mark.integration

SETS = ("sim.duration=4", "sim.lockstep_timeout=2.0", "sim.neighbour_timeout=1.0")
DEEP = b'{"step": 1, "t": 0.01, "zz": ' + b"[" * 5000 + b"]" * 5000 + b"}"  # ~10 kB, 5,000 levels


def _truth(run: Run) -> list[bytes]:
    return [p for _, _, p in read_mcap(run.mcap)[f"{run.namespace}/world/truth"]]


def _attack(run: Run, send) -> int:
    """Call `send(session, ns)` every 10 ms once the run has started, until it ends; the count."""
    session = zenoh.open(BusOptions(connect=[run.endpoint]).zenoh_config())
    sent = 0
    try:
        assert run.wait_started()
        while run.proc.poll() is None and sent < 400:
            sent += send(session, run.namespace)
            time.sleep(0.01)
    finally:
        session.close()
    return sent


def test_deeply_nested_messages_crash_nothing_and_change_no_truth(tmp_path):
    clean = Run(tmp_path, "paper-platoon", *SETS, seed=3, name="clean")
    code, _, err = clean.wait(timeout=180)
    assert code == 0, err
    dirty = Run(tmp_path, "paper-platoon", *SETS, seed=3, name="dirty")

    def send(session, ns) -> int:
        for key in ("robot/2/state", "world/truth", "events/robot/2", "not/in/the/contract"):
            session.put(f"{ns}/{key}", DEEP)
        return 4

    sent = _attack(dirty, send)
    code, result, err = dirty.wait(timeout=180)
    assert sent >= 40, sent
    assert code == 0 and "Traceback" not in err, err
    assert result["complete"] and result["missing"] == {}, result
    assert _truth(dirty) == _truth(clean), "nested messages changed the physics"
    rejected = result["rejected"]
    assert rejected.get("coordinator"), "the coordinator counts its own rejections"
    assert sum(rejected.get("recorder", {}).values()) >= sent // 2, rejected
    assert sum(rejected.get("world", {}).values()) >= sent // 8, rejected  # robot 2's state key
