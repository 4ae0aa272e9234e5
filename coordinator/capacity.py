"""Whether a run's processes fit in this machine's memory, worked out before any starts.

Each process of a run has a resident size that hardly depends on the scenario (measured
on a 3-robot run: a robot ~36 MB, the world ~200 MB with numba's code, the recorder ~67 MB,
the coordinator ~63 MB; docs/runtime.md). `robots.count = 10000` would be ~400 GB of
robots: refused in one line naming the limit, instead of a machine swapping to a halt.
"""
from __future__ import annotations

from pathlib import Path

MB = 1 << 20
PER_ROBOT = 40 * MB
FIXED = {"world": 256 * MB, "recorder": 128 * MB, "coordinator": 64 * MB}


def need(robots: int, record: bool) -> int:
    """Bytes of memory the processes of a run take (robots started here only)."""
    return robots * PER_ROBOT + FIXED["world"] + FIXED["coordinator"] + (FIXED["recorder"] if record else 0)


def machine_memory(meminfo: Path = Path("/proc/meminfo"),
                   cgroup: Path = Path("/sys/fs/cgroup/memory.max")) -> int | None:
    """This machine's memory in bytes (a container's limit when lower); None if unknown."""
    total = None
    try:
        for line in meminfo.read_text().splitlines():
            if line.startswith("MemTotal:"):
                total = int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        limit = cgroup.read_text().strip()
        if limit.isdigit():
            total = min(total, int(limit)) if total else int(limit)
    except OSError:
        pass
    return total


def refusal(robots: int, record: bool, memory: int | None) -> str | None:
    """Why a run of `robots` local robots cannot start on a machine with `memory` bytes, or None."""
    if memory is None:
        return None
    want = need(robots, record)
    if want <= memory:
        return None
    most = max(0, (memory - need(0, record)) // PER_ROBOT)
    return (f"{robots} robot processes need ~{want / (1 << 30):.1f} GiB of memory ({PER_ROBOT // MB} MB each, "
            f"plus the world and recorder) and this machine has {memory / (1 << 30):.1f} GiB: at most "
            f"{most} robots fit here (run the others elsewhere with --external-robot N)")
