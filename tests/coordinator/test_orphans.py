"""No orphans: SIGKILL the coordinator at moments from its first child to the end of the
run; no child outlives it by more than a few seconds and the recording, if the recorder
had opened it, is finalized (readable, indexed). An outsider holds a forged coordinator
token open meanwhile: the children must not be kept alive by it."""
from __future__ import annotations

import time

import pytest
import zenoh

from platoon_sim.protocol.runtime.options import BusOptions

from platoon_sim.recorder.read.reader import summary
from tests.helpers.processes import alive
from tests.helpers.runs import Run, wait_for

pytestmark = pytest.mark.integration


#: (children that must exist, seconds after that, whether the clock must have started)
MOMENTS = {"first child": (1, 0.0, False), "all children": (5, 0.0, False),
           "start-up": (5, 0.4, False), "just started": (5, 0.0, True), "mid-run": (5, 1.5, True)}


@pytest.mark.parametrize("moment", list(MOMENTS))
def test_sigkill_of_the_coordinator_leaves_no_child(tmp_path, moment):
    count, after, started = MOMENTS[moment]
    run = Run(tmp_path, "paper-platoon", "sim.duration=60", "sim.mode=\"realtime\"")
    assert wait_for(lambda: len(run.children()) >= count, timeout=60, interval=0.01)
    if started:
        assert run.wait_started()
    time.sleep(after)
    children = run.children()
    forger = zenoh.open(BusOptions(connect=[run.endpoint]).zenoh_config())
    token = forger.liveliness().declare_token(f"{run.namespace}/alive/coordinator/0")
    try:
        run.proc.kill()
        run.proc.wait(10)
        gone = wait_for(lambda: not alive(children), timeout=12.0)
    finally:
        token.undeclare()
        forger.close()
    assert gone, f"still alive after the coordinator died ({moment}): {alive(children)}"
    if run.mcap.exists():
        s = summary(run.mcap)
        assert not s.truncated, f"{moment}: the recorder left an unfinished file\n{run.recorder_log()}"
