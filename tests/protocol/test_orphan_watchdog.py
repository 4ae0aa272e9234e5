"""The orphan watchdog's last resort: a child whose shutdown hangs after its parent died is
ended anyway, says in its log where each thread was, and first runs what it registered with
`before_forced_exit` (the recorder closes its file there)."""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time

from tests.helpers.processes import ROOT, alive, wait_for

CHILD = textwrap.dedent("""
    import signal, sys, time
    from pathlib import Path
    from platoon_sim.protocol.runtime import orphans

    orphans.DEADLINE_S = 0.5  # (8 s in a run)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # a shutdown that never ends
    orphans.die_with_parent()
    orphans.before_forced_exit(lambda: Path(sys.argv[1]).write_text("closed"))
    print("ready", flush=True)
    while True:
        time.sleep(0.05)
""")

PARENT = textwrap.dedent("""
    import os, subprocess, sys, time
    env = dict(os.environ, PLATOON_PARENT_PID=str(os.getpid()))
    child = subprocess.Popen([sys.executable, "-c", sys.argv[1], sys.argv[2]], env=env,
                             stdout=sys.stdout, stderr=open(sys.argv[3], "w"))
    print(child.pid, flush=True)
    time.sleep(60)
""")


def test_a_child_whose_shutdown_hangs_is_ended_after_its_last_words(tmp_path):
    marker, log = tmp_path / "closed", tmp_path / "child.log"
    parent = subprocess.Popen([sys.executable, "-c", PARENT, CHILD, str(marker), str(log)], cwd=ROOT,
                              stdout=subprocess.PIPE, text=True, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    try:
        child = int(parent.stdout.readline())
        assert parent.stdout.readline().strip() == "ready"
        t0 = time.monotonic()
        parent.kill()
        parent.wait(10)
        assert wait_for(lambda: not alive([child]), timeout=10), "the hung child outlived its parent"
        assert time.monotonic() - t0 > 0.4, "ended before its deadline: the test did not hang its shutdown"
    finally:
        if parent.poll() is None:
            parent.kill()
    assert marker.read_text() == "closed", "what was registered before the forced exit did not run"
    text = log.read_text()
    assert "still shutting down" in text and "where each thread was" in text, text
    assert "parent watchdog" in text or "_watch" in text, text  # the stacks themselves
