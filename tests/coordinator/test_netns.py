"""A robot on another "host": its own network namespace, joined by a veth pair made by the
test, with its link cut for 2.5 s. Only that robot is failed, it rejoins when the link is
back, and the others finish, in lockstep and in real time. Needs root and iproute2 (the
test machines have both); traffic stays inside the pair the test made, which it removes."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import pytest
import zenoh

from platoon_sim.protocol.runtime.options import BusOptions
from platoon_sim.coordinator.launcher import terminate
from tests.helpers.processes import ROOT, free_port, wait_liveliness
from tests.helpers.netns import VethHost, can_make_namespaces
from tests.helpers.runs import events, read_mcap

pytestmark = [pytest.mark.integration, pytest.mark.alone]  # sub-second timeouts decide who has failed


@pytest.mark.parametrize("mode, sets", [
    ("lockstep", ["sim.duration=30", "sim.lockstep_timeout=1.5", "sim.neighbour_timeout=0.8"]),
    ("realtime", ["sim.duration=8", "sim.mode=\"realtime\"", "sim.lockstep_timeout=1.5", "sim.neighbour_timeout=0.8"]),
])
def test_robot_behind_a_cut_link_is_failed_alone_and_rejoins(tmp_path, mode, sets):
    assert can_make_namespaces(), "this test needs root and iproute2 (both are on the test machines)"
    port = free_port()
    host = VethHost(port)
    endpoint = f"tcp/{host.host_ip}:{port}"
    ns = f"nn{port}"
    env = dict(os.environ, PYTHONUNBUFFERED="1", PLATOON_ZENOH_MODE="client", PLATOON_ZENOH_CONNECT=endpoint,
               PLATOON_NAMESPACE=ns)
    procs: dict[str, subprocess.Popen] = {}
    logs = {}

    def start(name: str, args: list[str], prefix: list[str] = ()) -> None:
        logs[name] = open(tmp_path / f"{name}.log", "w")
        procs[name] = subprocess.Popen([*prefix, sys.executable, "-m", "platoon_sim.coordinator.cli", *args], cwd=ROOT, env=env,
                                       stdout=logs[name], stderr=subprocess.STDOUT)

    mcap = tmp_path / "run.mcap"
    try:
        start("router", ["router", "--listen", endpoint])
        run_args = ["run", "paper-platoon", "--attach", "--quiet", "--json"]
        for s in sets:
            run_args += ["--set", s]
        start("coordinator", run_args)
        start("world", ["world"])
        start("recorder", ["record", "--out", str(mcap)])
        start("robot1", ["robot", "--id", "1"])
        start("robot3", ["robot", "--id", "3"])
        start("robot2", ["robot", "--id", "2"], prefix=["ip", "netns", "exec", host.ns])
        watcher = zenoh.open(BusOptions(connect=[endpoint], mode="client").zenoh_config())
        try:
            assert wait_liveliness(watcher, f"{ns}/ready/coordinator/0", timeout=60), \
                (tmp_path / "coordinator.log").read_text()
        finally:
            watcher.close()
        time.sleep(1.0)
        host.link(False)
        time.sleep(2.5)  # longer than the lockstep timeout: robot 2 is failed while cut off
        host.link(True)
        try:
            code = procs["coordinator"].wait(timeout=90)
        except subprocess.TimeoutExpired:
            tails = {n: (tmp_path / f"{n}.log").read_text()[-1500:] for n in procs}
            raise AssertionError(f"the run did not end; logs: {tails}") from None
        out = (tmp_path / "coordinator.log").read_text()
        result = json.loads([line for line in out.splitlines() if line.startswith("{")][-1])
        assert result["complete"], out
        robots = {r["id"]: r for r in result["robots"]}
        assert not robots[1]["failed"] and not robots[3]["failed"], out
        assert code == 1, out  # robot 2 failed during the run: said by the exit status
        for name in ("world", "recorder", "robot1", "robot2", "robot3"):
            procs[name].wait(timeout=20)
        evs = events(read_mcap(mcap), ns)
        assert {e["robot"] for e in evs if e["kind"] == "robot_failed"} == {2}, [e["message"] for e in evs]
        assert any(e["kind"] == "robot_rejoined" and e["robot"] == 2 for e in evs), [e["message"] for e in evs]
    finally:
        terminate(list(procs.values()))
        for f in logs.values():
            f.close()
        host.remove()
