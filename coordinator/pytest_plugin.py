"""pytest plugin: the `platoon_run` fixture, for integration tests of your own robot software.

Registered through the `pytest11` entry point, so it is active in every pytest run of an
environment where platoon-sim is installed:

    def test_my_robot_keeps_the_spacing(platoon_run):
        result = platoon_run("paper-platoon", set={"sim.duration": 6.0}, seed=1,
                             external={2: [sys.executable, "my_robot.py", "--connect", "{connect}",
                                           "--id", "{id}", "--namespace", "{namespace}"]})
        assert result.exit_code == 0, result.diagnostics
        assert result.robots[2].spacing_max < 0.05

Each call runs the scenario with `platoon run` on a fresh loopback port and namespace,
leaves out the robots named in `external` and starts the given command lines instead
(`{connect}`, `{id}`, `{namespace}` filled in), waits for the end and returns a
`coordinator.harness.RunResult` (`port=` chooses the run's loopback port). `platoon_run.start(...)`
returns at once with a handle: `wait_for(key, predicate, timeout)` and `messages(key)` on the
run's messages while it goes, `wait()`, `wait_started()`, `children()`. Every process a test started is stopped when
the test ends, passed or failed. docs/own-robot.md has the details.
"""
from __future__ import annotations

import pytest

from platoon_sim.coordinator.harness import Harness


@pytest.fixture
def platoon_run(tmp_path):
    """Run a platoon scenario, some robots replaced by yours; see `coordinator.harness.Harness`."""
    harness = Harness(tmp_path / "platoon")
    try:
        yield harness
    finally:
        harness.close()
