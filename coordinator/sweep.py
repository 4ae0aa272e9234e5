"""`platoon sweep`: a study of in-process runs over a grid of scenario values, seeds and
random draws, on Dask (coordinator.study_engine) or in this process.

No zenoh and no processes per run: the same cores stepped in one process per run, so a grid
of dozens of runs takes seconds. Each row is the run's worst robot (largest encoder error, spacing RMS,
sideways position at the end), the total slip time and, for more than three robots, the
string stability numbers of `platoon report` (recorder.report.string_stability).
"""
from __future__ import annotations

import math


def run(args) -> int:
    """`platoon sweep` (its flags and engine: coordinator.study_cli)."""
    from coordinator.study_cli import run as study

    return study(args)


def sweep(scenario: str, overrides: list[str] = (), vary: list[str] = (), seeds: str | None = None,
          repeat: int | None = None, sample: list[str] = (), samples: int | None = None,
          seed: int | None = None, workers: int = 1, scheduler: str | None = None, out: str | None = None,
          plots: bool = True, processes: bool = False, task=None) -> list[dict]:
    """The study of `platoon sweep` for notebooks: its runs.csv rows, numbers as numbers.

    Same arguments as the flags (`vary=["limiter.safety=0.7:0.9:3"]`, `seeds="1-8"`,
    `sample=["surface.mu=uniform(0.4,0.6)"]`); `workers=1` runs here, more a LocalCluster,
    `scheduler` an existing cluster; `processes=True` makes each run a real `platoon run`
    (`--processes`). A run that fails is a row with its `error`. With `out`, the
    files of `--out` (and the plots unless `plots=False`); rerunning resumes.
    """
    import argparse

    from coordinator import study_run
    from coordinator.study_results import typed
    from coordinator.study_spec import spec_from_args

    args = argparse.Namespace(vary=list(vary), sample=list(sample), samples=samples, seed=seed, seeds=seeds,
                              repeat=repeat)
    study = study_run.Study(scenario, list(overrides), spec_from_args(args), None if out is None else _path(out),
                            ["coordinator.sweep.sweep", scenario], processes=processes)
    if task is None and processes:
        from coordinator.study_process import task_for

        task = task_for(study.out)
    todo = study_run.prepare(study)
    study_run.execute(study, todo, workers, scheduler, task=task or study_run.run_row)
    if study.out is not None and plots:
        from coordinator.study_report import write_plots

        write_plots(study.out)
    return typed(study.table())


def _path(out):
    from pathlib import Path

    return Path(out)


def _num(cell: str) -> float:
    return math.nan if cell in ("", "nan") else float(cell)


def print_grid(study) -> None:
    """The table of a plain grid (one run per point): the worst robot of each run."""
    from rich.console import Console
    from rich.table import Table

    rows = [(r.run.overrides, study.rows[r.run.index]) for r in study.runs]
    each = ", each a `platoon run`" if study.processes else ""
    table = Table(title=f"sweep of {study.scenario} ({len(rows)} runs, {study.engine}{each})")
    strings = any(row.get("string_rms_last") for _, row in rows)
    for col in ("values", "max |encoder - truth| [m]", "max spacing RMS [m]", "slip time, all robots [s]",
                "max |y| at the end [m]", "failed robots") + (
                    ("spacing RMS first / last follower [mm]", "amplification: worst (robot) / mean") if strings else ()):
        table.add_column(col)
    for combo, row in rows:
        if row["error"]:
            table.add_row(" ".join(combo) or "(as is)", f"error: {row['error']}", *[""] * (5 + 2 * strings))
            continue
        cells = [" ".join(combo) or "(as is)", f"{_num(row['max_encoder_error']):.4f}",
                 f"{_num(row['max_spacing_rms']):.4f}", f"{_num(row['total_slip_time']):.2f}",
                 f"{_num(row['max_drift']):.4f}", ", ".join(row["failed_ids"].split()) or "none"]
        if strings:
            if row.get("string_rms_last"):
                cells += [f"{1000 * _num(row['string_rms_first']):.2f} / {1000 * _num(row['string_rms_last']):.2f}",
                          f"x{_num(row['worst_amplification']):.2f} ({row['worst_amplification_robot']}) / "
                          f"x{_num(row['mean_amplification']):.3f}"]
            else:
                cells += ["-", "-"]
        table.add_row(*cells)
    Console(width=None if Console().is_terminal else 170).print(table)
