"""The recording is complete before the recorder leaves the bus: a zenoh undeclare that hangs
while the bus is torn down (its coordinator just died) may cost the process its orderly
exit, which the orphan watchdog then forces, but never the file."""
from __future__ import annotations

import threading

import pytest

from platoon_sim.protocol.runtime.options import BusOptions
from platoon_sim.recorder.read.reader import summary
from platoon_sim.recorder.record.process import RecorderProcess
from tests.helpers.processes import free_port, wait_for

pytestmark = pytest.mark.integration


class StuckUndeclare:
    """A declared zenoh entity whose undeclare hangs until `release` is set."""

    def __init__(self, sub, release: threading.Event):
        self.sub, self.release = sub, release

    def undeclare(self) -> None:
        self.release.wait(30)
        self.sub.undeclare()


def test_the_file_is_complete_even_if_leaving_the_bus_hangs(tmp_path):
    out = tmp_path / "hang.mcap"
    proc = RecorderProcess(BusOptions(listen=[f"tcp/127.0.0.1:{free_port()}"], namespace=f"h{free_port()}"),
                           out, flush_interval=0.05, log=lambda *a, **k: None)
    proc.start()
    release = threading.Event()
    node = proc.node  # every subscription and token the recorder declared, each stuck
    node._declared = [StuckUndeclare(entity, release) for entity in node._declared]
    finishing = threading.Thread(target=proc.finish, daemon=True)
    finishing.start()
    try:
        complete = wait_for(lambda: out.exists() and not summary(out).truncated, timeout=10, interval=0.05)
        assert finishing.is_alive(), "the stuck undeclare did not hold the finish: the test tests nothing"
    finally:
        release.set()
        finishing.join(10)
    assert complete, "the recording was left unfinished while the recorder was leaving the bus"
    assert not finishing.is_alive()
