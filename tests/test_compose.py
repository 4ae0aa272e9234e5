"""docker-compose.yml: it parses, names only real commands, and its topology runs.

There is no Docker engine on the test machines, so the topology is run without it: a zenoh
router (our `platoon router`, standing in for the eclipse/zenoh image) and every service's
own command and environment, in client mode against the router.
"""
from __future__ import annotations

import os
import subprocess
import sys
import tomllib

import pytest
import yaml

from coordinator.cli import build_parser
from tests.conftest import ROOT, free_port
from tests.runtime_helpers import read_mcap, wait_for

COMPOSE = ROOT / "docker-compose.yml"


def _services() -> dict:
    return yaml.safe_load(COMPOSE.read_text())["services"]


def test_compose_file_parses_and_names_only_real_commands():
    services = _services()
    assert {"router", "coordinator", "world", "recorder", "robot1", "robot2", "robot3"} <= set(services)
    zenoh_pin = next(d for d in tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
                     if d.startswith("eclipse-zenoh"))
    version = services["router"]["image"].split(":")[1]
    assert services["router"]["image"].startswith("eclipse/zenoh:")
    assert f">={version}" in zenoh_pin, "router image must match the Python zenoh version"
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    parser = build_parser()
    for name, svc in services.items():
        if name == "router":
            continue
        cmd = svc["command"]
        assert cmd[0] in scripts, f"{name}: {cmd[0]} is not a console script of this project"
        args = parser.parse_args(cmd[1:])  # exits (fails the test) on an unknown flag
        assert callable(args.func)
        env = svc["environment"]
        assert env["PLATOON_ZENOH_MODE"] == "client"
        assert env["PLATOON_ZENOH_CONNECT"] == "tcp/router:7447"
    assert "--attach" in services["coordinator"]["command"]
    assert (ROOT / "Dockerfile").exists()


@pytest.mark.integration
def test_compose_topology_runs_against_a_router(tmp_path):
    services = _services()
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    procs = {}
    logs = {}

    def start(name, cmd, env):
        logs[name] = open(tmp_path / f"{name}.log", "w")
        full_env = dict(os.environ, PYTHONUNBUFFERED="1")
        full_env.update({k: str(v).replace("tcp/router:7447", endpoint) for k, v in env.items()})
        cmd = [c.replace("/data/", f"{tmp_path}/") for c in cmd]
        procs[name] = subprocess.Popen([sys.executable, "-m", "coordinator.cli", *cmd[1:]], cwd=tmp_path,
                                       env=full_env, stdout=logs[name], stderr=subprocess.STDOUT)

    try:
        start("router", ["platoon", "router", "--listen", endpoint], {})
        for name, svc in services.items():
            if name != "router":
                start(name, svc["command"], svc["environment"])
        code = procs["coordinator"].wait(timeout=240)
        log = (tmp_path / "coordinator.log").read_text()
        assert code == 0, log
        assert "final positions" in log
        for name in ("world", "recorder", "robot1", "robot2", "robot3"):
            assert wait_for(lambda: procs[name].poll() is not None, timeout=20), f"{name} did not exit"
            assert procs[name].returncode == 0, (tmp_path / f"{name}.log").read_text()
        topics = read_mcap(tmp_path / "paper-platoon.mcap")
        assert len(topics["platoon/world/truth"]) > 100
        assert {f"platoon/robot/{i}/state" for i in (1, 2, 3)} <= set(topics)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(5)
                except subprocess.TimeoutExpired:
                    p.kill()
        for f in logs.values():
            f.close()


@pytest.mark.integration
def test_a_client_started_before_its_router_waits_for_it(tmp_path):
    """docker-compose starts containers in any order: a client must not give up at once."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    env = dict(os.environ, PYTHONUNBUFFERED="1", PLATOON_ZENOH_MODE="client", PLATOON_ZENOH_CONNECT=endpoint)
    rec = subprocess.Popen([sys.executable, "-m", "coordinator.cli", "record", "--out", str(tmp_path / "r.mcap"),
                            "--no-config"], cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                           text=True)
    router = None
    try:
        import time
        time.sleep(2.0)
        assert rec.poll() is None, f"the recorder gave up before the router was up: {rec.stdout.read()}"
        router = subprocess.Popen([sys.executable, "-m", "coordinator.cli", "router", "--listen", endpoint],
                                  cwd=ROOT, stdout=subprocess.DEVNULL)
        assert wait_for(lambda: (tmp_path / "r.mcap").exists(), timeout=30)
    finally:
        for p in (rec, router):
            if p is not None and p.poll() is None:
                p.terminate()
                p.wait(10)
    assert rec.returncode == 0
