"""Secrets stay secret: no child log holds a password even at RUST_LOG=trace, logs are for
their user alone, `secure init` refuses a folder with foreign files, and a run's fresh set
goes when the coordinator is killed."""
from __future__ import annotations

import glob
import json
import os
import stat
import subprocess
from pathlib import Path

import pytest

from tests.helpers.processes import platoon_cmd
from tests.helpers.runs import Run, wait_for

pytestmark = pytest.mark.integration


def _passwords(folder: Path) -> list[str]:
    return [line.split(":", 1)[1] for line in (folder / "passwords.txt").read_text().split() if ":" in line]


def test_no_log_holds_a_password_at_trace_and_logs_are_private(tmp_path):
    sset = tmp_path / "set"
    subprocess.run(platoon_cmd("secure", "init", str(sset), "--robots", "3"), check=True, capture_output=True)
    os.environ["RUST_LOG"] = "trace"  # the Run helper passes our environment on to the run
    try:
        run = Run(tmp_path, "paper-platoon", "sim.duration=0.5", extra=("--secure", str(sset)))
    finally:
        del os.environ["RUST_LOG"]
    code, result, err = run.wait(timeout=180)
    assert code == 0, err
    logs = sorted(run.logs.glob("*.log"))
    assert len(logs) == 5
    assert stat.S_IMODE(run.logs.stat().st_mode) == 0o700
    for log in logs:
        assert stat.S_IMODE(log.stat().st_mode) == 0o600, log
        text = log.read_text(errors="replace")
        assert "TRACE" in text or "DEBUG" in text, f"{log.name}: RUST_LOG=trace did not reach it"
        for password in _passwords(sset):
            assert password not in text, f"{log.name} holds a password"


def test_secure_init_refuses_a_folder_with_foreign_files(tmp_path):
    folder = tmp_path / "set"
    folder.mkdir()
    (folder / "planted.json").write_text("{}")
    proc = subprocess.run(platoon_cmd("secure", "init", str(folder), "--force"), capture_output=True, text=True)
    assert proc.returncode == 2 and "planted.json" in proc.stderr, proc.stderr
    assert sorted(p.name for p in folder.iterdir()) == ["planted.json"]  # nothing written beside it


def test_a_fresh_set_goes_when_the_coordinator_is_killed(tmp_path):
    run = Run(tmp_path, "paper-platoon", "sim.duration=60", extra=("--secure",))

    def its_set() -> str | None:
        for folder in glob.glob("/tmp/platoon-secure-*"):
            try:
                if json.loads(Path(folder, "set.json").read_text())["namespace"] == run.namespace:
                    return folder
            except (OSError, ValueError, KeyError):
                continue
        return None

    folder = wait_for(its_set, timeout=60)
    assert folder and stat.S_IMODE(os.stat(folder).st_mode) == 0o700
    assert wait_for(lambda: len(run.children()) >= 1, timeout=60)
    run.proc.kill()
    run.proc.wait(10)
    assert wait_for(lambda: not os.path.exists(folder), timeout=10), f"{folder} outlived the coordinator"
