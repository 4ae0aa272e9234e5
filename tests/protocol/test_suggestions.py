"""The first mistakes a user makes, told in one line with the likely fix: a misspelt
scenario or `--set` key gets "did you mean ...?", and a value out of range names the
bundled scenario by its name, not a path into site-packages."""
from __future__ import annotations

import pytest

from platoon_sim.protocol.scenario.spec import Scenario
from platoon_sim.protocol.scenario.suggest import all_keys, did_you_mean
from platoon_sim.coordinator.cli import main


@pytest.fixture
def _one_error_line(capsys):
    """`platoon ARGS` (the CLI's own entry point, in this process): exit 2 and its one line."""
    def call(*args: str) -> str:
        assert main(list(args)) == 2
        err = capsys.readouterr().err
        lines = err.strip().splitlines()
        assert len(lines) == 1, err
        return lines[0]
    return call


@pytest.mark.parametrize("args, fix", [
    (("run", "paper-platon"), "did you mean `paper-platoon`"),
    (("run", "paper-platoon", "--set", "limiter.safty=0.8"), "did you mean `limiter.safety`"),
    (("run", "paper-platoon", "--set", "safety=0.8"), "did you mean `limiter.safety`"),
    (("params", "--set", "limitr.safety=0.8"), "did you mean `limiter.safety`"),
])
def test_a_misspelling_gets_did_you_mean(_one_error_line, args, fix):
    assert fix in _one_error_line(*args)


def test_a_range_error_names_the_bundled_scenario_not_its_path(_one_error_line):
    line = _one_error_line("run", "paper-platoon", "--set", "limiter.safety=5", "--no-record")
    assert "scenario `paper-platoon`" in line and "`limiter.safety` must be in" in line, line
    assert ".toml" not in line and "site-packages" not in line, line


def test_did_you_mean_stays_quiet_when_nothing_is_close():
    assert did_you_mean("zzzz", ["sim.duration", "limiter.safety"]) == ""
    assert {"sim.duration", "limiter.safety"} <= set(all_keys(Scenario))
