"""Shared test helpers: free loopback ports, running `platoon` as a real process."""
from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(predicate, timeout: float, interval: float = 0.02):
    """Poll `predicate` until it is truthy or `timeout` passes; its last value."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    return predicate()


def wait_liveliness(session, key: str, timeout: float = 10.0) -> bool:
    """True once a liveliness token matching `key` is visible from the zenoh `session`."""
    def present() -> bool:
        return any(r.ok is not None for r in session.liveliness().get(key, timeout=0.5))
    return bool(wait_for(present, timeout, interval=0.05))


def platoon_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "coordinator.cli", *args]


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
