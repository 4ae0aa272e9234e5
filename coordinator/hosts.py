"""How `platoon run` places its robots in processes: one each, or K to a robot host.

On two cores the cost of a step grows with the number of processes, not the work: each
robot process is a wake-up per delivery. A robot host runs K robots (each its own node on
the bus, docs/runtime.md "Robot hosts") in one process. `robots.per_process = 0` (the
default) lets the run pick: one robot per process below AUTO_FROM robots (the shape of a
small platoon, peer to peer), else K = max(AUTO_MIN, ceil(N / AUTO_HOSTS)).
"""
from __future__ import annotations

import math

#: robots from which the run packs robots into hosts by itself (as it picks the hub)
AUTO_FROM = 31
AUTO_HOSTS = 4  # hosts the run aims for: two per core of a two-core machine
AUTO_MIN = 10  # robots per host at least, when packing (30 robots: 10 per process was best)


def per_process(count: int, asked: int) -> tuple[int, bool]:
    """(K, picked by the run) for `count` robots and `robots.per_process = asked`."""
    if asked > 0:
        return min(asked, count), False
    if count < AUTO_FROM:
        return 1, True
    return min(count, max(AUTO_MIN, math.ceil(count / AUTO_HOSTS))), True


def groups(count: int, k: int, external: list[int] = ()) -> list[list[int]]:
    """The robots this run starts, K to a group in id order (external robots left out)."""
    ids = [rid for rid in range(1, count + 1) if rid not in set(external)]
    return [ids[i:i + k] for i in range(0, len(ids), k)]


def labels(count: int, k: int, external: list[int] = ()) -> tuple[str, ...]:
    """The `--ids` of the robot hosts a run starts (none when K = 1)."""
    from platoon_sim.protocol.runtime.argtypes import format_ids
    return tuple(format_ids(g) for g in groups(count, k, external)) if k > 1 else ()


def start_robots(launcher, count: int, k: int, external: list[int]) -> None:
    """One `platoon robot` per robot (K = 1), or one `platoon robot-host` per group."""
    for group in groups(count, k, external):
        if k == 1:
            launcher.start("robot", group[0])
        else:
            launcher.start("robot-host", group[0], ids=tuple(group))


def describe(count: int, k: int, picked: bool, external: list[int] = ()) -> str:
    """The run's line about it, e.g. `robots: 4 hosts of up to 25 (robots.per_process=25, picked from 100 robots)`."""
    if k == 1:
        return ""
    n = len(groups(count, k, external))
    why = f"picked from {count} robots; set robots.per_process to choose" if picked else "robots.per_process"
    return f"robots: {n} host process(es) of up to {k} robots each ({why})"


def say_exited(exited, said: set[str], console) -> None:
    """Say once, as it happens, that a robot host died and which robots fail with it."""
    for c in exited:
        if c.role == "robot-host" and c.name not in said:
            said.add(c.name)
            console.print(f"[red]error[/] the {c.name} process exited (status {c.proc.returncode}): "
                          f"robots {', '.join(map(str, c.ids))} fail with it")


def failed_names(crashed, robots_failed: set[int]) -> list[str]:
    """The failed components to name at the end: a robot host that died with its robots,
    then every other failed robot (a lone robot's process with its exit status)."""
    names, covered = [], set()
    for c in crashed:
        if c.role == "robot-host":
            names.append(f"{c.name} (exit status {c.proc.returncode}: robots {', '.join(map(str, c.ids))})")
            covered.update(c.ids)
    status = {c.rid: c.proc.returncode for c in crashed if c.role == "robot"}
    names += [f"robot {r} (exit status {status[r]})" if r in status else f"robot {r}"
              for r in sorted(robots_failed - covered)]
    return names
