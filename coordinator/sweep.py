"""`platoon sweep`: the in-process loop over a grid of scenario values, for fast studies.

No zenoh and no processes: the same cores stepped in one process, so a grid of dozens of
runs takes seconds. Each row is the run's worst robot (largest encoder error, spacing RMS,
sideways position at the end), the total slip time and, for more than three robots, the
string stability numbers of `platoon report` (analysis.stability.string_stability).
"""
from __future__ import annotations

import itertools
import json
import math

from platoon_sim.coordinator.inprocess import run_inprocess
from platoon_sim.coordinator.scenarios import load_scenario
from platoon_sim.protocol.scenario.spec import ScenarioError
from platoon_sim.protocol.runtime.argtypes import add_set_argument


def _grid(vary: list[str]) -> list[list[str]]:
    axes = []
    for item in vary:
        key, sep, values = item.partition("=")
        if not sep or not values:
            raise ScenarioError(f"--vary needs KEY=V1,V2,..., got `{item}`")
        axes.append([f"{key}={v}" for v in values.split(",")])
    return [list(combo) for combo in itertools.product(*axes)] if axes else [[]]


def run(args) -> int:
    from rich.console import Console
    from rich.progress import track
    from rich.table import Table

    from platoon_sim.analysis.stability import string_stability

    grid = _grid(args.vary)
    scenarios = [load_scenario(args.scenario, list(args.overrides) + combo, args.seed) for combo in grid]
    rows = []
    console = Console(stderr=True)
    for combo, sc in track(list(zip(grid, scenarios)), description="sweeping", console=console,
                           disable=args.json or not console.is_terminal):
        res = run_inprocess(sc, trace=False).summary
        robots = res.rows()
        row = {
            "set": combo,
            "max_encoder_error": max(r["encoder_minus_truth"] for r in robots),
            "max_spacing_rms": max((r["spacing_rms"] for r in robots if not math.isnan(r["spacing_rms"])),
                                   default=math.nan),
            "total_slip_time": sum(r["slip_time"] for r in robots),
            "failed": [r["id"] for r in robots if r["failed"]],
            "max_drift": max(abs(r["truth_y"]) for r in robots),
        }
        ss = string_stability(res)
        if ss is not None:
            worst, at = ss.worst_amplification
            row.update(string_ids=ss.ids, string_max=ss.max_error, string_rms=ss.rms_error,
                       worst_amplification=worst, worst_amplification_robot=at,
                       mean_amplification=ss.mean_amplification)
        rows.append(row)
    if args.json:
        for row in rows:
            print(json.dumps(row))
        return 0
    table = Table(title=f"sweep of {args.scenario} ({len(rows)} runs, in-process)")
    strings = any("string_rms" in row for row in rows)
    for col in ("values", "max |encoder - truth| [m]", "max spacing RMS [m]", "slip time, all robots [s]",
                "max |y| at the end [m]", "failed robots") + (
                    ("spacing RMS first / last follower [mm]", "amplification: worst (robot) / mean") if strings else ()):
        table.add_column(col)
    for row in rows:
        cells = [" ".join(row["set"]) or "(as is)", f"{row['max_encoder_error']:.4f}",
                 f"{row['max_spacing_rms']:.4f}", f"{row['total_slip_time']:.2f}", f"{row['max_drift']:.4f}",
                 ", ".join(map(str, row["failed"])) or "none"]
        if strings:
            if "string_rms" in row:
                cells += [f"{1000 * row['string_rms'][0]:.2f} / {1000 * row['string_rms'][-1]:.2f}",
                          f"x{row['worst_amplification']:.2f} ({row['worst_amplification_robot']}) / "
                          f"x{row['mean_amplification']:.3f}"]
            else:
                cells += ["-", "-"]
        table.add_row(*cells)
    Console(width=None if Console().is_terminal else 170).print(table)
    return 0


def add_arguments(p) -> None:
    p.add_argument("scenario")
    add_set_argument(p)
    p.add_argument("--vary", action="append", default=[], metavar="KEY=V1,V2,...",
                   help="a value list to sweep (repeatable: the grid is the product)")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--json", action="store_true", help="one JSON object per run instead of a table")
