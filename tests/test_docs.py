"""The docs keep up with the code: every scenario key is documented."""
from __future__ import annotations

import msgspec

from protocol.scenario import Scenario
from tests.conftest import ROOT


def test_every_scenario_key_is_in_docs_scenarios_md():
    text = (ROOT / "docs" / "scenarios.md").read_text()
    missing = []
    for f in msgspec.structs.fields(Scenario):
        t = f.type
        if isinstance(t, type) and issubclass(t, msgspec.Struct):
            missing += [f"{f.name}.{g.name}" for g in msgspec.structs.fields(t) if f"`{f.name}.{g.name}`" not in text]
    assert not missing, f"undocumented scenario keys: {missing}"


def test_readme_leads_with_the_two_commands():
    lines = [l for l in (ROOT / "README.md").read_text().splitlines() if l.startswith("make ")]
    assert lines[0].startswith("make run") and lines[1].startswith("make test")
    assert "make test" in (ROOT / ".ci" / "run").read_text()
