"""Each role imports only what it needs: 30 robots start at once on two cores, and every
module a robot imports is paid 30 times (numpy alone was ~40 ms of a robot's ~140 ms)."""
from __future__ import annotations

import subprocess
import sys

import pytest

from tests.conftest import ROOT

HEAVY = {"numpy", "numba", "rich", "mcap", "zstandard", "lz4", "recorder", "world"}


def _imported(module: str) -> set[str]:
    code = (f"import sys, coordinator.cli, {module}\n"
            "print(' '.join(sorted({name.split('.')[0] for name in sys.modules})))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    return set(out.stdout.split())


@pytest.mark.parametrize("module, allowed", [
    ("robot_agent.process", set()),
    ("world.process", {"numpy", "numba", "world"}),
])
def test_a_role_imports_none_of_the_heavy_packages_it_does_not_use(module, allowed):
    imported = _imported(module)
    assert module.split(".")[0] in imported and "zenoh" in imported
    assert imported & HEAVY == allowed
