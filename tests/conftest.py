"""Fixtures every test can ask for; the helpers themselves are in tests/helpers/."""
from __future__ import annotations


import pytest

from tests.helpers.processes import free_port

# The `platoon_run` fixture. The `pytest11` entry point already loads it where the package is
# installed; naming it here too keeps it available without the install (pytest loads it once).
pytest_plugins = ["platoon_sim.coordinator.pytest_plugin"]


@pytest.fixture
def port() -> int:
    return free_port()


@pytest.fixture
def endpoint(port) -> str:
    return f"tcp/127.0.0.1:{port}"
