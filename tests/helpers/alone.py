"""`@pytest.mark.alone`: a test that runs with no other test of the suite beside it.

The suite runs on pytest-xdist's workers (`make test`: `-n 2`), two tests at a time. A test
whose assertions are about pace (a real-time run keeping up with the wall clock, a live
Foxglove client that must not fall behind the server) would judge the machine's load, not
the code, if a CPU-bound run of the other worker shared the two cores with it. Such tests
take a lock across the workers exclusively; every other test takes it shared. A turnstile
in front gives the exclusive taker priority: once it waits, no new shared taker starts, so
it runs as soon as the tests already running end. Without xdist there is one process and
the locks are never contended.
"""
from __future__ import annotations

import contextlib
import fcntl
import os
from pathlib import Path

MARK = "alone"


def shared_dir(basetemp: Path) -> Path | None:
    """The folder this run's workers share (pytest's base temporary folder holds one per
    worker), or None when the suite is not split over workers."""
    return basetemp.parent if os.environ.get("PYTEST_XDIST_WORKER") else None


@contextlib.contextmanager
def taking_turns(where: Path | None, alone: bool):
    """Hold the suite's lock, exclusively for an `alone` test, shared for any other."""
    if where is None:
        yield
        return
    with open(where / "turnstile", "a") as turnstile, open(where / "room", "a") as room:
        fcntl.flock(turnstile, fcntl.LOCK_EX)  # a waiting `alone` test holds it: no one new gets in
        try:
            fcntl.flock(room, fcntl.LOCK_EX if alone else fcntl.LOCK_SH)
        finally:
            if not alone:
                fcntl.flock(turnstile, fcntl.LOCK_UN)
        try:
            yield
        finally:
            fcntl.flock(room, fcntl.LOCK_UN)
            if alone:
                fcntl.flock(turnstile, fcntl.LOCK_UN)
