"""Finding scenarios: a bundled name (`paper-platoon`) or a path to a TOML file."""
from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path

from platoon_sim.protocol.scenario.spec import Scenario, ScenarioError

from platoon_sim.protocol.scenario.load import load
from platoon_sim.protocol.scenario.suggest import did_you_mean


def bundled() -> dict[str, Path]:
    """name -> file of every scenario in the `scenarios` package (package data, so this
    works from any directory after a plain `pip install`, not only in a checkout)."""
    files = [f for f in resources.files("platoon_sim.scenarios").iterdir() if f.name.endswith(".toml")]
    return {f.name.removesuffix(".toml"): Path(str(f)) for f in sorted(files, key=lambda f: f.name)}


def resolve(name_or_path: str) -> Path:
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        if not path.exists():
            raise ScenarioError(f"scenario file not found: {path}")
        return path
    known = bundled()
    if name_or_path in known:
        return known[name_or_path]
    raise ScenarioError(f"no scenario named `{name_or_path}`; {did_you_mean(name_or_path, known)}"
                        f"bundled: {', '.join(known) or 'none'} "
                        "(or give a path to a .toml file)")


def load_scenario(name_or_path: str, overrides=(), seed: int | None = None) -> Scenario:
    return scenario_loader(name_or_path)(overrides, seed)


def scenario_loader(name_or_path: str):
    """`load(overrides, seed)` of one scenario, found once: a study loads it once per run, and
    listing the bundled scenarios twice per load was a third of resolving a study."""
    path = resolve(name_or_path)
    bundled_name = name_or_path if path == bundled().get(name_or_path) else None
    source = f"scenario `{bundled_name}` (bundled)" if bundled_name else None

    def load_one(overrides=(), seed: int | None = None) -> Scenario:
        return load(path, overrides, seed, source=source)

    return load_one


def add_arguments(p) -> None:
    """No flags: it lists what is bundled."""


def run(args) -> int:
    from rich.console import Console
    from rich.table import Table

    table = Table(title="bundled scenarios (platoon run NAME)")
    table.add_column("name")
    table.add_column("robots", justify="right")
    table.add_column("description")
    for name, path in bundled().items():
        data = tomllib.loads(path.read_text())
        table.add_row(name, str(data.get("robots", {}).get("count", 3)), data.get("description", ""))
    Console().print(table)
    return 0
