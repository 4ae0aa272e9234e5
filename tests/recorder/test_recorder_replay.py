"""`replay` republishes a recording over real zenoh; `info` describes one."""
from __future__ import annotations

import json
import time

import pytest

from tests.helpers.processes import run_module, wait_for
from tests.helpers.recordings import Listener, make_replay_recording as make_recording

from platoon_sim.recorder.channels import is_internal
from platoon_sim.recorder.read import reader

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    return make_recording(tmp_path_factory.mktemp("replay") / "rec.mcap")


@pytest.fixture
def listener():
    lst = Listener()
    yield lst
    lst.close()


def replay(listener, recording, *args):
    return run_module("platoon_sim.coordinator.cli", "replay", str(recording), "--connect", listener.ep, "--wait", "5", "--quiet", *args)


def test_replay_same_messages_same_order(listener, recording):
    expected = [(t, d) for t, _, _, d in reader.iter_messages(recording) if not is_internal(t)]
    assert len(expected) == 30 * 4 + 1
    r = replay(listener, recording, "--rate", "max")
    assert r.returncode == 0, r.stderr
    assert wait_for(lambda: len(listener.got) >= len(expected), timeout=5)
    time.sleep(0.1)
    assert [(k, d) for k, d, _ in listener.got] == expected  # no /foxglove/*, no _rejected


def test_replay_topics_filter_and_timing(listener, recording):
    t0 = time.monotonic()
    r = replay(listener, recording, "--topics", "robot/2/*", "--topics", "platoon/sim/clock", "--rate", "2",
               "--start", "0.1", "--end", "0.5")
    assert r.returncode == 0, r.stderr
    expected = [(t, d) for t, log, _, d in reader.iter_messages(recording, ["platoon/robot/2/pose",
                                                                          "platoon/sim/clock"])
                if 100_000_000 <= log <= 500_000_000]
    assert wait_for(lambda: len(listener.got) >= len(expected), timeout=5)
    time.sleep(0.1)
    assert [(k, d) for k, d, _ in listener.got] == expected
    assert {k for k, _, _ in listener.got} == {"platoon/robot/2/pose", "platoon/sim/clock"}
    # 0.4 s of simulated time at rate 2: about 0.2 s of wall time between first and last
    span = listener.got[-1][2] - listener.got[0][2]
    assert 0.15 <= span <= 0.6, span
    assert time.monotonic() - t0 < 10


def test_replay_namespace_swap(listener, recording):
    r = replay(listener, recording, "--rate", "0", "--topics", "*/sim/clock", "--namespace", "other")
    assert r.returncode == 0, r.stderr
    assert wait_for(lambda: len(listener.got) >= 30, timeout=5)
    assert {k for k, _, _ in listener.got} == {"other/sim/clock"}


def test_replay_errors(listener, recording, tmp_path):
    r = replay(listener, recording, "--topics", "no/such/*")
    assert r.returncode == 2 and "no channel matches no/such/*" in r.stderr
    assert "Traceback" not in r.stderr
    bad = tmp_path / "bad.mcap"
    bad.write_text("not a recording")
    r = replay(listener, bad)
    assert r.returncode == 2 and "bad.mcap: not an MCAP recording" in r.stderr and "Traceback" not in r.stderr
    r = replay(listener, recording, "--rate", "fast")
    assert r.returncode == 2 and "rate must be a number" in r.stderr


def test_info_prints_channels(recording):
    r = run_module("platoon_sim.recorder.read.info", str(recording))
    assert r.returncode == 0, r.stderr
    out = r.stdout
    for topic in ("platoon/sim/clock", "platoon/robot/1/pose", "/foxglove/tf", "/foxglove/scene", "platoon/_rejected"):
        assert topic in out
    assert "platoon.Pose" in out and "foxglove.SceneUpdate" in out
    assert "replay-test" in out and "robots.count=2" in out
    assert "rejected messages: 1" in out
    assert "duration (sim): 0.600 s" in out
    j = json.loads(run_module("platoon_sim.recorder.read.info", str(recording), "--json").stdout)
    counts = {c["topic"]: c["count"] for c in j["channels"]}
    assert counts["platoon/robot/2/pose"] == 30 and j["rejected"] == 1 and j["complete"] is True
    assert j["scenario"]["name"] == "replay-test"


def test_info_bad_file(tmp_path):
    bad = tmp_path / "junk.mcap"
    bad.write_bytes(b"\x00" * 100)
    r = run_module("platoon_sim.recorder.read.info", str(bad))
    assert r.returncode == 2
    assert r.stderr.strip() == f"error: {bad}: not an MCAP recording (bad magic bytes)"
    r = run_module("platoon_sim.recorder.read.info", str(tmp_path / "missing.mcap"))
    assert r.returncode == 2 and "missing.mcap: no such file" in r.stderr and "Traceback" not in r.stderr


def test_info_on_cut_file(tmp_path):
    data = make_recording(tmp_path / "full.mcap", flush_each_step=True).read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    r = run_module("platoon_sim.recorder.read.info", str(cut))
    assert r.returncode == 1, r.stderr  # damaged (cut): described, exit 1
    assert "cut short" in r.stdout and "platoon/sim/clock" in r.stdout and "--recover" in r.stdout
