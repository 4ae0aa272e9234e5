"""The docs' generating scripts (docs/make_*.py) loaded as modules, for tests that run a
cheap part of them: they are scripts beside the docs, not installed code."""
from __future__ import annotations

import importlib.util
from types import ModuleType

from tests.helpers.processes import ROOT


def docs_script(name: str) -> ModuleType:
    """A fresh module of docs/NAME.py (fresh: a test may set its constants)."""
    spec = importlib.util.spec_from_file_location(name, ROOT / "docs" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
