"""docs/own-robot.md shows the `NS/config` a robot gets: every value it shows is the real
reply's (the coordinator serves `spec.to_json` of the resolved scenario), and the keys it
calls liveliness tokens are the contract's."""
from __future__ import annotations

import json
import re

from platoon_sim.coordinator.scenarios import load_scenario
from platoon_sim.protocol.scenario.spec import to_json
from platoon_sim.protocol.wire.keys import CHANNELS
from tests.helpers.processes import ROOT

DOC = (ROOT / "docs" / "own-robot.md").read_text()


def _shown(shown, real, where="") -> None:
    """Every key shown (but the `...` placeholders) has the real reply's value."""
    assert isinstance(real, dict), where
    for key, value in shown.items():
        if key == "...":
            continue
        assert key in real, f"{where}{key} is not in NS/config"
        if isinstance(value, dict):
            _shown(value, real[key], f"{where}{key}.")
        else:
            assert real[key] == value, f"{where}{key}: the doc shows {value!r}, the run serves {real[key]!r}"


def test_the_config_example_is_what_the_run_serves():
    block = re.search(r"<!-- config example -->\n```json\n(.*?)```", DOC, re.S).group(1)
    real = json.loads(to_json(load_scenario("paper-platoon")))
    _shown(json.loads(block), real)
    assert set(real) - {"contract_version", "name", "description"} <= set(re.findall(r"\w+", block))


def test_the_liveliness_tokens_the_doc_names_are_the_contracts():
    tokens = {c.pattern for c in CHANNELS if "liveliness token" in c.publisher}
    section = DOC.split("### Liveliness tokens and data keys")[1].split("\n## ")[0]
    named = set(re.findall(r"\| `NS/([a-z]+/\{role\}/\{id\})` \|", section))
    assert named == {"alive/{role}/{id}", "ready/{role}/{id}"} and named <= tokens, (named, tokens)
