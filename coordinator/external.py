"""`platoon run --external-robot N`: robots the run does not start but waits for.

The coordinator starts everything else and its start gate waits for the external robot's
ready token like any other (docs/own-robot.md). A person usually starts that robot by
hand, so the gate then waits at least `EXTERNAL_STARTUP_TIMEOUT` seconds instead of the
scenario's `sim.startup_timeout` (30 s by default), unless the scenario asks for longer.
"""
from __future__ import annotations

from platoon_sim.protocol.errors import UserError

EXTERNAL_STARTUP_TIMEOUT = 600.0  # s: time for someone to start their robot by hand
EXAMPLE = "platoon example-robot"  # shipped in the package: works after a pip install


def check(ids: list[int], count: int, attach: bool) -> list[int]:
    """The external robot ids, sorted and unique; a user error if one is not in 1..count."""
    if ids and attach:
        raise UserError("--external-robot has no effect with --attach (which starts no process at all)")
    bad = sorted({i for i in ids if not 1 <= i <= count})
    if bad:
        raise UserError(f"--external-robot {bad[0]}: this scenario's robots are 1..{count}")
    return sorted(set(ids))


def startup_timeout(ids: list[int], scenario_timeout: float) -> float:
    return max(scenario_timeout, EXTERNAL_STARTUP_TIMEOUT) if ids else scenario_timeout


def instructions(ids: list[int], connect: list[str], namespace: str, timeout: float) -> str:
    """What the run waits for and how to start it, for the console."""
    endpoint = connect[0] if connect else "tcp/127.0.0.1:7447"
    lines = []
    for rid in ids:
        lines += [f"[bold]waiting for external robot {rid}[/] (this run does not start it); start it, e.g. with",
                  f"    {EXAMPLE} --connect {endpoint} --id {rid} --namespace {namespace}",
                  f"  (the example robot, zenoh and json only; `{EXAMPLE} --source` prints it to copy)",
                  "  or, this project's own robot:",
                  f"    platoon robot --id {rid} --connect {endpoint} --namespace {namespace}"]
    tokens = ", ".join(f"{namespace}/ready/robot/{rid}" for rid in ids)
    lines += [f"endpoint {endpoint}, namespace {namespace}: the run starts once it sees {tokens}",
              f"(docs/contract.md); waiting up to {timeout:.0f} s, Ctrl-C to give up"]
    return "\n".join(lines)
