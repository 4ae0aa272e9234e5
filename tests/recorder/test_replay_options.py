"""Every `platoon replay` option against a real zenoh subscriber: pacing from --start,
gapless --loop, pause / resume / step / seek over the bus and from a terminal,
--start-paused, --delay, --clock, --exclude, --regex and several files merged."""
from __future__ import annotations

import json
import os
import pty
import signal
import subprocess
import termios
import time

import pytest

from platoon_sim.recorder.record.writer import RecordingWriter
from tests.helpers.processes import PYTHON, ROOT, child_env, run_module, start_module, wait_for, wait_liveliness
from tests.helpers.recordings import Listener, make_replay_recording as make_recording

pytestmark = pytest.mark.integration

CTL = "platoon/replay/control"


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """Clock, two poses and truth every 20 ms for 30 steps (0 .. 0.58 s), namespace platoon."""
    return make_recording(tmp_path_factory.mktemp("small") / "small.mcap")


@pytest.fixture(scope="module")
def big(tmp_path_factory):
    """120k messages on another channel before 1.0 s (slow to skip), then the clock every
    20 ms from 1.0 to 1.6 s."""
    path = tmp_path_factory.mktemp("big") / "big.mcap"
    w = RecordingWriter(path, flush_interval=0)
    w.add_metadata("recording", {"namespace": "platoon"})
    for i in range(120_000):
        w.write("platoon/noise", i * 8_000, 0, b'{"i":%d}' % i, "json", b"{}")
    for k in range(31):
        w.write("platoon/sim/clock", 1_000_000_000 + k * 20_000_000, 0, b'{"step":%d,"t":%.2f}' % (k, 1 + k * 0.02),
                "json", b"{}")
    w.close()
    return path


@pytest.fixture
def listener():
    lst = Listener()
    yield lst
    lst.close()


def start(listener, recording, *args, **kw) -> subprocess.Popen:
    return start_module("platoon_sim.coordinator.cli", "replay", *map(str, recording if isinstance(recording, list) else
                                                          [recording]),
                        "--connect", listener.ep, "--wait", "5", "--quiet", *args, **kw)


def finish(proc: subprocess.Popen, timeout: float = 10) -> tuple[int, str]:
    try:
        _, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
    return proc.returncode, err


def steps(listener, key="platoon/sim/clock") -> list[int]:
    return [json.loads(d)["step"] for k, d, _ in list(listener.got) if k == key]


def arrivals(listener, key="platoon/sim/clock") -> list[float]:
    return [t for k, _, t in list(listener.got) if k == key]


def send(listener, **cmd) -> None:
    listener.session.put(CTL, json.dumps(cmd))


def status_where(listener, pred, timeout=5.0):
    return wait_for(lambda: next((s for s, _ in reversed(list(listener.status)) if pred(s)), None), timeout)


def ready(listener) -> None:
    assert wait_liveliness(listener.session, "platoon/alive/replay/0", 10), "replay never came up"


# ---------------------------------------------------------------------------- pacing

def test_start_paces_from_the_first_message_at_start(listener, big):
    """Skipping 120k messages to reach --start once came out of the pacing: the first
    messages went in a burst. Now each goes (log - start) / rate after the first."""
    proc = start(listener, big, "--topics", "sim/clock", "--start", "1.1", "--end", "1.5", "--rate", "1")
    code, err = finish(proc)
    assert code == 0, err
    assert steps(listener) == list(range(5, 26))
    t = arrivals(listener)
    drift = sorted(abs(b - t[0] - 0.02 * i) for i, b in enumerate(t))
    # the old burst put every message up to 0.4 s early; a loaded machine may delay a few
    assert drift[int(0.8 * len(drift))] < 0.08, drift
    assert 0.36 <= t[-1] - t[0] <= 0.8


def test_loop_is_gapless(listener, big):
    """Passes 1.1 .. 1.3 s, each needing a skip past 120k messages: the messages keep one
    20 ms line across the seams."""
    proc = start(listener, big, "--topics", "sim/clock", "--start", "1.1", "--end", "1.3", "--loop")
    try:
        assert wait_for(lambda: len(steps(listener)) >= 30, timeout=10)
    finally:
        proc.send_signal(signal.SIGINT)
    code, err = finish(proc)
    assert code == 0, err
    got = steps(listener)[:30]
    assert got == (list(range(5, 16)) * 3)[:30]
    t = arrivals(listener)[:30]
    drift = sorted(abs(t[i] - t[0] - 0.02 * i) for i in range(30))
    # a gap at a seam shifts every later message (it was 0.4 s); a loaded machine delays a few
    assert drift[int(0.8 * len(drift))] < 0.08, [round(d, 3) for d in drift]


# ---------------------------------------------------------------------------- control

def test_start_paused_step_seek_resume_over_the_bus(listener, small):
    proc = start(listener, small, "--topics", "sim/clock", "--start-paused")
    try:
        ready(listener)
        assert status_where(listener, lambda s: s["state"] == "paused")
        time.sleep(0.3)
        assert steps(listener) == []  # paused: nothing goes out
        send(listener, command="step")
        assert wait_for(lambda: steps(listener) == [0], timeout=5)
        send(listener, command="step", count=3)
        assert wait_for(lambda: len(steps(listener)) == 4, timeout=5)
        assert status_where(listener, lambda s: s["state"] == "paused" and s["sent"] == 4 and s["t"] == 0.06)
        send(listener, command="seek", t=0.4)
        assert status_where(listener, lambda s: s["state"] == "paused" and s["t"] == pytest.approx(0.4))
        time.sleep(0.2)
        assert len(steps(listener)) == 4  # a seek while paused sends nothing
        send(listener, command="resume")
        assert wait_for(lambda: len(steps(listener)) == 14, timeout=5)
    finally:
        code, err = finish(proc)
    assert code == 0, err
    assert steps(listener) == [0, 1, 2, 3] + list(range(20, 30))
    t = arrivals(listener)[4:]
    assert 0.12 <= t[-1] - t[0] <= 0.6  # 20 .. 29: 0.18 s at rate 1
    assert status_where(listener, lambda s: s["state"] == "done" and s["sent"] == 14)


def test_pause_and_resume_mid_play(listener, small):
    proc = start(listener, small, "--topics", "sim/clock", "--rate", "0.5")
    try:
        ready(listener)
        assert wait_for(lambda: len(steps(listener)) >= 5, timeout=5)
        send(listener, command="pause")
        paused = status_where(listener, lambda s: s["state"] == "paused")
        assert paused and paused["sent"] < 30
        time.sleep(0.05)
        n = len(steps(listener))
        time.sleep(0.4)  # at rate 0.5 that would be 5 more messages
        assert len(steps(listener)) == n == paused["sent"]
        send(listener, command="resume")
    finally:
        code, err = finish(proc)
    assert code == 0, err
    assert steps(listener) == list(range(30))  # nothing lost, nothing twice


def test_bad_command_is_one_warning_and_ignored(listener, small):
    proc = start(listener, small, "--topics", "sim/clock", "--start-paused")
    try:
        ready(listener)
        listener.session.put(CTL, b'{"command": "rewind"}')
        send(listener, command="resume")
    finally:
        code, err = finish(proc)
    assert code == 0 and steps(listener) == list(range(30))
    assert err.count("warning: ignored a command on platoon/replay/control") == 1 and "Traceback" not in err


def test_keyboard_in_a_terminal(listener, small):
    """In a terminal: space resumes a --start-paused replay, q quits; the terminal is restored."""
    master, slave = pty.openpty()
    before = termios.tcgetattr(slave)
    proc = subprocess.Popen([PYTHON, "-m", "platoon_sim.coordinator.cli", "replay", str(small), "--connect", listener.ep,
                             "--wait", "5", "--quiet", "--topics", "sim/clock", "--start-paused", "--rate", "0.25"],
                            cwd=ROOT, env=child_env(), stdin=slave, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        ready(listener)
        assert status_where(listener, lambda s: s["state"] == "paused")
        time.sleep(0.3)
        assert steps(listener) == []
        os.write(master, b" ")
        assert wait_for(lambda: len(steps(listener)) >= 3, timeout=5)
        os.write(master, b"q")
        code, err = finish(proc, timeout=5)
        assert code == 0, err
        assert 3 <= len(steps(listener)) < 30  # quit long before the 2.3 s the rest would take
        after = termios.tcgetattr(slave)
        assert after[3] & (termios.ICANON | termios.ECHO) == before[3] & (termios.ICANON | termios.ECHO)
    finally:
        if proc.poll() is None:
            proc.kill()
        os.close(master)
        os.close(slave)


# ---------------------------------------------------------------------------- options

def test_clock_publishes_the_playback_time(listener, small):
    proc = start(listener, small, "--topics", "robot/1/pose", "--clock", "50", "--start-paused")
    try:
        ready(listener)
        time.sleep(0.5)
        paused = [json.loads(d) for k, d, _ in list(listener.got) if k == "platoon/sim/clock"]
        assert len(paused) >= 5 and {c["t"] for c in paused} == {0.0}  # ticking while paused, time frozen
        send(listener, command="resume")
        assert wait_for(lambda: len(steps(listener, "platoon/robot/1/pose")) == 30, timeout=5)
    finally:
        code, err = finish(proc)
    assert code == 0, err
    clock = [json.loads(d) for k, d, _ in list(listener.got) if k == "platoon/sim/clock"][len(paused):]
    ts = [c["t"] for c in clock]
    assert ts == sorted(ts) and 0 < ts[-1] <= 0.6  # never past the end of the recording (0.58 s + its last event)
    assert len(clock) >= 5  # ~0.6 s at 50 Hz: ~30
    assert all(c["step"] == round(c["t"] / 0.02) for c in clock)  # the recording's step is 20 ms


def test_delay_waits_before_the_first_message(listener, small):
    seen = []
    token = listener.session.liveliness().declare_subscriber(
        "platoon/alive/replay/*", lambda s: seen.append(time.monotonic()))
    try:
        proc = start(listener, small, "--topics", "sim/clock", "--rate", "max", "--delay", "1.0")
        code, err = finish(proc)
    finally:
        token.undeclare()
    assert code == 0, err and seen
    first = arrivals(listener)[0]
    assert 0.9 <= first - seen[0] <= 5.0


def test_exclude_and_regex(listener, small):
    r = run_module("platoon_sim.coordinator.cli", "replay", str(small), "--connect", listener.ep, "--wait", "5", "--quiet",
                   "--rate", "max", "--topics", "robot/*", "--exclude", "robot/2/*")
    assert r.returncode == 0, r.stderr
    assert wait_for(lambda: len(listener.got) >= 30, timeout=5)
    time.sleep(0.1)
    assert {k for k, _, _ in listener.got} == {"platoon/robot/1/pose"}
    listener.got.clear()
    r = run_module("platoon_sim.coordinator.cli", "replay", str(small), "--connect", listener.ep, "--wait", "5", "--quiet",
                   "--rate", "max", "--regex", "--topics", "platoon/(sim|world)/.*", "--exclude", ".*truth")
    assert r.returncode == 0, r.stderr
    assert wait_for(lambda: len(listener.got) >= 31, timeout=5)
    time.sleep(0.1)
    assert {k for k, _, _ in listener.got} == {"platoon/sim/clock", "platoon/sim/control"}
    r = run_module("platoon_sim.coordinator.cli", "replay", str(small), "--connect", listener.ep, "--regex", "--topics", "sim/(")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "bad regular expression" in r.stderr
    r = run_module("platoon_sim.coordinator.cli", "replay", str(small), "--connect", listener.ep, "--exclude", "*")
    assert r.returncode == 2 and "no channel matches (all) without *" in r.stderr


def test_several_files_merge_by_log_time(listener, small, tmp_path):
    other = tmp_path / "other.mcap"
    w = RecordingWriter(other, flush_interval=0)
    w.add_metadata("recording", {"namespace": "other"})
    for k in range(30):  # 10 ms after each of small's clock ticks
        w.write("other/sim/clock", 10_000_000 + k * 20_000_000, 0, b'{"step":%d,"t":%.2f}' % (k, 0.01 + 0.02 * k),
                "json", b"{}")
    w.close()
    r = run_module("platoon_sim.coordinator.cli", "replay", str(small), str(other), "--connect", listener.ep, "--wait", "5",
                   "--quiet", "--rate", "max", "--topics", "sim/clock")
    assert r.returncode == 0, r.stderr
    assert wait_for(lambda: len(listener.got) >= 60, timeout=5)
    time.sleep(0.1)
    keys = [k for k, _, _ in listener.got]
    assert keys == ["platoon/sim/clock", "other/sim/clock"] * 30
    ts = [json.loads(d)["t"] for _, d, _ in listener.got]
    assert ts == sorted(ts)
