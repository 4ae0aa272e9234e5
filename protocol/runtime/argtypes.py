"""Argument types for the command line: a bad value is refused by argparse in one line
naming the flag (exit 2), before any process or session is started."""
from __future__ import annotations

import argparse
import math
from pathlib import Path


def bounded(kind: type, lo: float, hi: float, what: str = "a number", above: bool = False):
    """An int or float in [lo, hi] (finite), e.g. `--wait`, `--id`; in (lo, hi] with `above`.
    The one range check of every numeric flag, so every one is refused in the same words."""

    def convert(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"`{text}` is not {what}") from None
        if not (math.isfinite(value) and (lo < value if above else lo <= value) and value <= hi):
            raise argparse.ArgumentTypeError(f"`{text}` must be {what} in {'(' if above else '['}{lo:g}, {hi:g}]")
        return value

    convert.__name__ = kind.__name__  # argparse names the type in its messages
    return convert


def folder(text: str) -> str:
    """A folder that exists or can be made: refused when a file is in the way."""
    path = Path(text)
    for p in (path, *path.parents):
        if p.exists():
            if not p.is_dir():
                raise argparse.ArgumentTypeError(f"`{text}` cannot be a folder: `{p}` is a file")
            break
    return text


def out_file(text: str) -> str:
    """A file to write: refused when it is a folder or its folder is a file."""
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"`{text}` is a folder, not a file name")
    folder(str(path.parent))
    return text


def refuse_existing(flag: str, path: str | Path | None, overwrite: bool, shown: str | None = None) -> None:
    """A recording is the only copy of a run: like `ros2 bag record`, an output `path` that exists
    is refused (one line, exit 2) unless `overwrite`. `shown` is the name the user gave, if the
    file checked is another (the first part of a split recording)."""
    if path and not overwrite and Path(path).exists():
        from platoon_sim.protocol.errors import UserError

        also = f" ({path} exists)" if shown is not None else ""
        raise UserError(f"{flag} {shown if shown is not None else path}: the file exists{also} (a recording of "
                        "an earlier run?); pass --overwrite to replace it, or name another file")


def add_set_argument(p) -> None:
    """`--set KEY=VALUE`, the scenario override every scenario-taking command has."""
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario value, e.g. --set limiter.safety=0.8 (repeatable; "
                        "values are TOML: numbers, true/false, [arrays], \"strings\")")


def parse_ids(text: str) -> list[int]:
    """`1-25`, `3`, `1,4,7-9` as a sorted list of distinct ids; ValueError naming what is wrong."""
    out: set[int] = set()
    for part in text.split(","):
        lo, sep, hi = part.strip().partition("-")
        try:
            a, b = int(lo), int(hi) if sep else int(lo)
        except ValueError:
            raise ValueError(f"`{part.strip()}` is not a robot id or a range like 1-25") from None
        if not 1 <= a <= b <= 10000:
            raise ValueError(f"`{part.strip()}`: ids are 1..10000, a range low to high")
        out.update(range(a, b + 1))
    return sorted(out)


def format_ids(ids: list[int]) -> str:
    """The shortest `--ids` text for `ids` (`1-25`, `1-3,7`)."""
    parts, i = [], 0
    while i < len(ids):
        j = i
        while j + 1 < len(ids) and ids[j + 1] == ids[j] + 1:
            j += 1
        parts.append(str(ids[i]) if i == j else f"{ids[i]}-{ids[j]}")
        i = j + 1
    return ",".join(parts)


def robot_ids(text: str) -> list[int]:
    """`--ids 1-25`: argparse's type for a robot host's robots."""
    try:
        return parse_ids(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
