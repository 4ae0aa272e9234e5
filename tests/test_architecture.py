"""The layout docs/architecture.md describes is the code's: packages exist, imports point only
where its table allows, there is no import circle, and no package outgrows the rest."""
from __future__ import annotations

import ast
import re
import tomllib
from collections import defaultdict
from pathlib import Path

import pytest

from tests.helpers.processes import ROOT

NS = "platoon_sim"
TOPS = ("protocol", "world", "robot_agent", "coordinator", "recorder", "analysis", "scenarios")
DOC = ROOT / "docs" / "architecture.md"


def _rules() -> dict[str, set[str] | None]:
    """package -> the packages it may import (None: anything), from the doc's table."""
    text = DOC.read_text()
    table = text[text.index("<!-- import rules -->"):text.index("<!-- end of import rules -->")]
    rules: dict[str, set[str] | None] = {}
    for line in table.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 2 or not cells[0].startswith("`"):
            continue
        allowed = re.findall(r"`([\w.]+)`", cells[1])
        rules[cells[0].strip("`")] = None if cells[1] == "everything" else set(allowed)
    return rules


def _modules() -> dict[str, Path]:
    """Every module of the project by its dotted name without the namespace."""
    out = {}
    for top in TOPS:
        for f in sorted((ROOT / top).rglob("*.py")):
            name = ".".join(f.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
            out[name] = f
    return out


MODULES = _modules()


def _imports(path: Path) -> set[str]:
    """The project modules `path` imports, at any depth of the file (lazy imports count too)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = []
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith(NS + "."):
            base = node.module[len(NS) + 1:]
            names = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name[len(NS) + 1:] for a in node.names if a.name.startswith(NS + ".")]
        for n in names:
            while n not in MODULES and "." in n:  # `import a.b.attr` style: the module part
                n = n.rsplit(".", 1)[0]
            found.add(n)
    return found


GRAPH = {name: _imports(path) - {name} for name, path in MODULES.items()}


def _unit(module: str, rules) -> str:
    """The package of the doc's table a module belongs to: its own folder, or the nearest above."""
    parts = module.split(".")
    is_pkg = MODULES[module].name == "__init__.py"
    for n in range(len(parts) if is_pkg else len(parts) - 1, 0, -1):
        if ".".join(parts[:n]) in rules:
            return ".".join(parts[:n])
    raise AssertionError(f"{module} belongs to no package of docs/architecture.md's table")


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import circle of `graph`, or None (depth-first search with colours)."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                return stack[stack.index(m):] + [m]
            if m not in state and (found := visit(m)):
                return found
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state and (found := visit(n)):
            return found
    return None


def test_every_package_the_doc_names_exists_and_every_module_has_one():
    rules = _rules()
    assert len(rules) >= 10, "the import-rule table of docs/architecture.md was not found"
    for pkg in rules:
        assert (ROOT / pkg.replace(".", "/") / "__init__.py").is_file(), f"{pkg} is in the doc but not in the tree"
        for other in rules[pkg] or ():
            assert other in rules, f"{pkg} may import {other}, which the table does not list"
    for module in MODULES:
        _unit(module, rules)


def test_imports_follow_the_docs_rules():
    rules = _rules()
    wrong = []
    for module, deps in GRAPH.items():
        src = _unit(module, rules)
        for dep in deps:
            dst = _unit(dep, rules)
            if dst != src and rules[src] is not None and dst not in rules[src]:
                wrong.append(f"{module} imports {dep} ({src} may not import {dst})")
    assert not wrong, "\n".join(wrong)


def test_there_is_no_import_circle_between_modules_or_packages():
    assert _cycle(GRAPH) is None, " -> ".join(_cycle(GRAPH))
    rules = _rules()
    units: dict[str, set[str]] = defaultdict(set)
    for module, deps in GRAPH.items():
        units[_unit(module, rules)] |= {_unit(d, rules) for d in deps} - {_unit(module, rules)}
    assert _cycle(units) is None, " -> ".join(_cycle(units))


@pytest.mark.parametrize("package", ["world", "robot_agent"])
def test_the_functional_cores_do_no_io(package):
    """Only the process shell of the world and of a robot touches zenoh or the bus plumbing."""
    for module, path in MODULES.items():
        if not module.startswith(package + ".") or module == f"{package}.process":
            continue
        text = path.read_text()
        assert not re.search(r"^\s*(import zenoh|from zenoh)", text, re.M), f"{module} imports zenoh"
        bad = [d for d in GRAPH[module] if d.startswith("platoon_sim.protocol.runtime")]
        assert not bad, f"{module} imports {bad}"


def test_no_package_holds_more_than_30_percent_of_the_lines():
    lines = {top: sum(len(p.read_text().splitlines()) for m, p in MODULES.items() if m.split(".")[0] == top)
             for top in TOPS}
    total = sum(lines.values())
    for top, n in lines.items():
        assert n <= 0.30 * total, f"{top} holds {n} of {total} lines ({n / total:.0%})"


def test_pyproject_installs_every_package_under_one_name():
    conf = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    packages = {m for m, p in MODULES.items() if p.name == "__init__.py"}
    assert set(conf["packages"]) == {f"{NS}.{p}" for p in packages}
    assert conf["package-dir"] == {f"{NS}.{top}": top for top in TOPS}


MAX_MODULE_LINES = 450
MAX_FUNCTION_LINES = 60
EXEMPT = {ROOT / "world" / "kernel.py"}  # the numba kernel: one compiled loop, kept whole for speed


def test_modules_and_functions_stay_small():
    """A module has one job and a function one step of it; the numba kernel is the exception."""
    big = []
    for module, path in MODULES.items():
        if path in EXEMPT:
            continue
        text = path.read_text()
        if len(text.splitlines()) > MAX_MODULE_LINES:
            big.append(f"{module}: {len(text.splitlines())} lines")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_FUNCTION_LINES:
                    big.append(f"{module}.{node.name}: {n} lines")
    assert not big, "\n".join(big)
