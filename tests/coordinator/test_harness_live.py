"""The `platoon_run` fixture as a test harness, as launch_testing is for ROS 2 nodes: a run on
the port the test names, and its messages to wait for and assert on while the run goes."""
from __future__ import annotations

from tests.helpers.processes import free_port


def test_a_test_chooses_the_port_waits_for_a_message_and_reads_every_one(platoon_run):
    port = free_port()
    run = platoon_run.start("paper-single", set={"sim.duration": 2.0}, port=port)
    assert run.endpoint == f"tcp/127.0.0.1:{port}"
    halfway = run.wait_for("robot/1/state", lambda m: m["step"] >= 100, timeout=60)  # while the run goes
    assert halfway is not None and halfway["step"] == 100
    result = run.wait(timeout=120)
    assert result.exit_code == 0, result.diagnostics
    states = run.messages("robot/1/state")
    assert [s["step"] for s in states] == list(range(200))  # from the first step on: none missed
    assert run.messages("robot/*/state") == states
    assert run.messages(f"{run.namespace}/world/summary")[-1]["step"] == result.data["steps"]
    assert run.wait_for("robot/1/state", lambda m: m["step"] > 10_000, timeout=0.2) is None
