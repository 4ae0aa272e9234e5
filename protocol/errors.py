"""The one base of every error a user can cause, with the exit status it ends a command with.

`platoon` prints any `PlatoonError` as one line (`platoon COMMAND: error: ...`) and exits
with its `exit_code`; anything else is a bug and keeps its traceback. Each package raises
its own subclass (`ScenarioError`, `BusOptionError`, `RecordingError`, `UserError`) so a
caller can tell them apart, and no caller needs to know them all.
"""
from __future__ import annotations


class PlatoonError(Exception):
    """A mistake in what the user gave (a file, a flag, a value): one line, `exit_code`."""

    exit_code = 2


class UserError(PlatoonError):
    """A user's mistake found by a command itself (a bad file, a bad key, a busy port)."""
