"""The `platoon_run` plugin's plumbing: registration, `set=` values, command-line placeholders."""
from __future__ import annotations

import sys
from importlib.metadata import entry_points

import platoon_sim.coordinator.pytest_plugin as plugin
from platoon_sim.coordinator.harness import Harness, fill, set_args
from platoon_sim.protocol.scenario.load import apply_overrides


def test_the_plugin_is_registered_once_although_named_twice(request):
    eps = [ep for ep in entry_points(group="pytest11") if ep.value == "platoon_sim.coordinator.pytest_plugin"]
    assert len(eps) == 1, "the pytest11 entry point is missing (reinstall: pip install -e .)"
    pm = request.config.pluginmanager
    assert [name for name, p in pm.list_name_plugin() if p is plugin] == ["platoon_sim.coordinator.pytest_plugin"]


def test_the_fixture_is_a_harness(platoon_run):
    assert isinstance(platoon_run, Harness) and platoon_run.handles == []


def test_set_values_reach_the_scenario_as_the_python_values_given():
    given = {"sim.duration": 2.5, "sim.seed": 7, "limiter.enabled": False, "name": 'say "hi"\\',
             "profile.v": [0.0, 0.25, 0.0], "faults": [{"kind": "kill", "robot": 3, "t": 1e-05}]}
    args = set_args(given)
    assert args[::2] == ["--set"] * len(given)
    data = apply_overrides({}, args[1::2])
    flat = {"sim.duration": data["sim"]["duration"], "sim.seed": data["sim"]["seed"],
            "limiter.enabled": data["limiter"]["enabled"], "name": data["name"], "profile.v": data["profile"]["v"],
            "faults": data["faults"]}
    assert flat == given
    assert set_args(["sim.duration=2"]) == ["--set", "sim.duration=2"]


def test_placeholders_are_filled_and_other_braces_kept():
    cmd = [sys.executable, "r.py", "--connect", "{connect}", "--id", "{id}", "--ns={namespace}", '{"k": 1}']
    out = fill(cmd, connect="tcp/127.0.0.1:9", id=2, namespace="t9")
    assert out == [sys.executable, "r.py", "--connect", "tcp/127.0.0.1:9", "--id", "2", "--ns=t9", '{"k": 1}']
