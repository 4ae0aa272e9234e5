"""Each role imports only what it needs: 30 robots start at once on two cores, and every
module a robot imports is paid 30 times (numpy alone was ~40 ms of a robot's ~140 ms)."""
from __future__ import annotations

import subprocess
import sys

import pytest

from tests.helpers.processes import ROOT

HEAVY = {"numpy", "numba", "rich", "mcap", "zstandard", "lz4", "recorder", "world"}


def _imported(module: str) -> set[str]:
    code = (f"import sys, platoon_sim.coordinator.cli, {module}\n"
            "top = lambda n: n.split('.')[1 if n.startswith('platoon_sim.') else 0]\n"
            "print(' '.join(sorted({top(name) for name in sys.modules})))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    return set(out.stdout.split())


@pytest.mark.parametrize("module, allowed", [
    ("platoon_sim.robot_agent.process", set()),
    ("platoon_sim.world.process", {"numpy", "numba", "world"}),
])
def test_a_role_imports_none_of_the_heavy_packages_it_does_not_use(module, allowed):
    imported = _imported(module)
    assert module.split(".")[1] in imported and "zenoh" in imported
    assert imported & HEAVY == allowed


def test_the_launcher_compiles_the_childrens_code_even_when_python_would_not(tmp_path):
    """Editable installs and PYTHONDONTWRITEBYTECODE leave no bytecode: without it each of
    30 robots would compile its modules from source at start-up."""
    import os
    import shutil

    for pkg in ("protocol", "robot_agent"):
        shutil.copytree(ROOT / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    code = "import sys; from pathlib import Path; from platoon_sim.coordinator.launcher import byte_compile; byte_compile(Path(sys.argv[1]))"
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1")
    subprocess.run([sys.executable, "-c", code, str(tmp_path)], cwd=ROOT, env=env, check=True)
    for module in ("protocol/runtime/bus.py", "robot_agent/core.py", "robot_agent/process.py"):
        src = tmp_path / module
        cached = src.parent / "__pycache__" / f"{src.stem}.{sys.implementation.cache_tag}.pyc"
        assert cached.is_file(), module
