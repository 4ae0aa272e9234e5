"""A lockstep recording loses nothing under a bounded flood: random bytes, 1 MB payloads and
wrong types on the run's keys and others, from an outsider's plain zenoh client. Lockstep may
slow down; the file holds every truth, every state and every sensors message."""
from __future__ import annotations

import json
import random

import pytest
import zenoh

from platoon_sim.protocol.runtime.options import BusOptions
from tests.helpers.runs import Run, read_mcap
from tests.helpers.attackers import flood

pytestmark = pytest.mark.integration

KEYS = ["robot/1/state", "robot/2/state", "robot/3/sensors", "world/truth", "camera/poses", "events/robot/1",
        "sim/clock", "junk/a", "junk/b"]
FLOOD = 3000  # messages in all


def _payloads(rng: random.Random) -> list[bytes]:
    return [bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 300))), b"x" * (1 << 20),
            json.dumps({"step": "one", "t": [1, 2]}).encode(), b'{"step": 3, "t": NaN}',
            json.dumps({"a": "b" * 30_000}).encode()]


def test_a_bounded_flood_loses_nothing_of_a_lockstep_recording(tmp_path):
    run = Run(tmp_path, "paper-platoon", "sim.duration=5", "sim.lockstep_timeout=5.0",
              "sim.neighbour_timeout=2.0", seed=2)
    rng = random.Random(11)
    payloads = _payloads(rng)
    session = zenoh.open(BusOptions(connect=[run.endpoint]).zenoh_config())
    try:
        assert run.wait_started()
        sent = flood(session, run.namespace, KEYS, lambda: payloads, rng, running=lambda: run.proc.poll() is None,
                     limit=FLOOD, seconds=240, pause=0.001)
    finally:
        session.close()
    code, result, err = run.wait(timeout=240)
    assert code == 0 and result["complete"], (err, result and result.get("missing"))
    assert result["missing"] == {}, (result["missing"], result["missing_truth_steps"])
    steps = result["steps"]
    topics = read_mcap(run.mcap)
    ns = run.namespace
    assert len(topics[f"{ns}/world/truth"]) == steps + 1
    for rid in (1, 2, 3):  # a robot answers the sensors of steps 0..steps-1
        seqs = sorted(json.loads(p)["seq"] for _, _, p in topics[f"{ns}/robot/{rid}/state"])
        assert seqs == list(range(steps)), (rid, len(seqs))
        assert len(topics[f"{ns}/robot/{rid}/sensors"]) == steps, rid
    print(f"flood: {sent} messages, {steps} steps recorded whole")
