"""Shared test helpers: free loopback ports, running `platoon` as a real process."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from platoon_sim.coordinator.harness import free_port, wait_for, wait_liveliness  # noqa: F401 (shared with the plugin)

ROOT = Path(__file__).resolve().parent.parent
# The `platoon_run` fixture. The `pytest11` entry point already loads it where the package is
# installed; naming it here too keeps it available without the install (pytest loads it once).
pytest_plugins = ["platoon_sim.coordinator.pytest_plugin"]


def platoon_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "platoon_sim.coordinator.cli", *args]


def run_platoon(*args: str, timeout: float = 120, cwd: Path | None = None, env: dict | None = None):
    """Run `platoon ARGS` to completion and return the CompletedProcess (text)."""
    full_env = dict(os.environ, PYTHONUNBUFFERED="1", **(env or {}))
    return subprocess.run(platoon_cmd(*args), capture_output=True, text=True, timeout=timeout,
                          cwd=cwd or ROOT, env=full_env)


@pytest.fixture
def port() -> int:
    return free_port()


@pytest.fixture
def endpoint(port) -> str:
    return f"tcp/127.0.0.1:{port}"
