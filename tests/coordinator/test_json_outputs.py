"""Every `--json` output is JSON a strict parser reads (Node's `JSON.parse`, jq): no NaN or
Infinity, `null` for a missing number (a leader has no spacing error)."""
from __future__ import annotations

import json
import math

from platoon_sim.coordinator.cli import build_parser
from platoon_sim.protocol.jsonout import dumps
from tests.helpers.processes import run_platoon
from tests.helpers.runs import Run

#: the commands whose --json this module runs (a new one fails `test_every_json_command_is_covered`)
COVERED = {"run", "info", "params", "sweep"}


def _reject(name: str):
    raise ValueError(f"not JSON: {name}")


def strict(text: str) -> list:
    """Every JSON document printed, one per line or one indented object, parsed strictly."""
    text = text.strip()
    try:
        return [json.loads(text, parse_constant=_reject)]
    except json.JSONDecodeError:
        return [json.loads(line, parse_constant=_reject) for line in text.splitlines() if line.startswith("{")]


def test_every_json_command_is_covered():
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    with_json = {name for name, p in sub.choices.items()
                 if any("--json" in a.option_strings for a in p._actions)}
    assert with_json == COVERED


def test_dumps_writes_null_for_missing_numbers():
    import numpy as np

    text = dumps({"a": math.nan, "b": [math.inf, -math.inf, 1.5], "c": np.float32("nan"), "d": np.arange(2)})
    assert json.loads(text, parse_constant=_reject) == {"a": None, "b": [None, None, 1.5], "c": None, "d": [0, 1]}


def test_run_prints_strict_json(tmp_path):
    run = Run(tmp_path, "paper-platoon", "sim.duration=1.0")
    out, err = run.proc.communicate(timeout=120)
    assert run.proc.returncode == 0, err
    [data] = strict(out)
    leader = next(r for r in data["robots"] if r["id"] == 1)
    assert "spacing_rms" in leader and leader["spacing_rms"] is None
    assert all(isinstance(r["slip_time"], float) for r in data["robots"])
    info = run_platoon("info", str(run.mcap), "--json")
    assert info.returncode == 0, info.stderr
    [described] = strict(info.stdout)
    assert described and isinstance(described, dict)


def test_params_and_sweep_print_strict_json():
    params = run_platoon("params", "paper-platoon", "--json")
    assert params.returncode == 0, params.stderr
    assert strict(params.stdout)[0]["derived"]["tau_max"] > 0
    sweep = run_platoon("sweep", "paper-single", "--set", "sim.duration=0.5", "--vary",
                        "limiter.enabled=true,false", "--workers", "1", "--json", timeout=120)
    assert sweep.returncode == 0, sweep.stderr
    rows = strict(sweep.stdout)
    assert len(rows) == 2 and all(isinstance(r, dict) for r in rows)
