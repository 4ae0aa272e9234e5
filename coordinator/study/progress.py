"""The progress bar of a study on a terminal: done / failed / running, and the time left.

Nothing is drawn when stderr is not a terminal (a pipe, a CI log, a test). The running count
is what the cluster can hold at once (its threads) against what is left.
"""
from __future__ import annotations

from contextlib import contextmanager


@contextmanager
def study_progress(total: int, enabled: bool = True):
    """Yield the `progress(event, n)` callback of coordinator.study.run.execute."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    console = Console(stderr=True)
    if not enabled or not console.is_terminal or total == 0:
        def quiet(event: str, n: int) -> None:  # the dashboard's link still, the bar not
            if event.startswith("dashboard "):
                console.print(f"Dask dashboard: {event.removeprefix('dashboard ')}", highlight=False)

        yield quiet
        return
    state = {"done": 0, "failed": 0, "threads": 1}
    bar = Progress(TextColumn("sweeping"), BarColumn(), MofNCompleteColumn(),
                   TextColumn("{task.fields[failed]} failed, {task.fields[running]} running"),
                   TimeRemainingColumn(), console=console, transient=False)
    task = bar.add_task("sweep", total=total, failed=0, running=0)

    def running() -> int:
        return min(state["threads"], total - state["done"] - state["failed"])

    def progress(event: str, n: int) -> None:
        if event == "start":
            state["threads"] = max(1, n)
        elif event.startswith("dashboard "):
            bar.console.print(f"Dask dashboard: {event.removeprefix('dashboard ')}", highlight=False)
        else:
            state[event] += n
        bar.update(task, completed=state["done"] + state["failed"], failed=state["failed"], running=running())

    with bar:
        yield progress
