"""Opening a file named by a user only when it is a regular file, and reading it bounded.

A FIFO blocks the reader forever, a device never ends, a directory or a symlink loop
raises something nobody expected: `regular_file` refuses each of them before anything is
opened, naming what the path is, so a command on a hostile path ends at once with one line.
"""
from __future__ import annotations

import os
import stat
from pathlib import Path


class NotARegularFile(OSError):
    """The path exists but is no regular file (or cannot be looked at); the text says what it is."""


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def regular_file(path: str | Path) -> os.stat_result:
    """The stat of `path`, a regular file (symlinks followed); FileNotFoundError when it does
    not exist, NotARegularFile for anything else (a symlink loop included)."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        if os.path.islink(path):
            raise NotARegularFile(f"{path}: a dangling symbolic link") from None
        raise
    except OSError as exc:  # ELOOP, ENAMETOOLONG, EACCES on a parent, ...
        raise NotARegularFile(f"{path}: cannot be looked at ({exc.strerror or exc})") from None
    if not stat.S_ISREG(st.st_mode):
        raise NotARegularFile(f"{path}: is {_kind(st.st_mode)}, not a file")
    return st


def read_bounded(path: str | Path, limit: int) -> bytes:
    """The whole of a regular file of at most `limit` bytes (NotARegularFile otherwise)."""
    regular_file(path)
    with open(path, "rb") as f:
        raw = f.read(limit + 1)
    if len(raw) > limit:
        raise NotARegularFile(f"{path}: over {limit} bytes")
    return raw
