"""Commands to a running `platoon replay`: from the bus (scripts, tests) and the keyboard.

Bus: `NS/replay/control` takes JSON `{"command": "pause" | "resume" | "step" | "seek",
"t": seconds (seek), "count": messages (step, default 1)}`; the player answers every
command it applied, and its start and end, on `NS/replay/status` with
`{"state": "playing" | "paused" | "done", "t": seconds, "sent": messages}`.

Foxglove (`replay --foxglove`): the app's timeline sends play / pause with a speed and
perhaps a seek time; `playback_commands` turns one request into the same command tuples.

Keyboard (only when stdin is a terminal), as in `ros2 bag play`: space pauses and
resumes, right arrow (or `s`) plays the next message while paused, up / down arrows
change the rate by 10 %; and `]` / `[` seek 1 s forward / back, `0` to the start, `q` quits.
"""
from __future__ import annotations

import os
import select
import sys
import threading
from typing import Callable, Literal

import msgspec


class ReplayControl(msgspec.Struct, forbid_unknown_fields=True):
    command: Literal["pause", "resume", "step", "seek"]
    t: float | None = None
    count: int = 1


class ReplayStatus(msgspec.Struct):
    state: Literal["playing", "paused", "done"]
    t: float
    sent: int


def control_key(ns: str) -> str:
    return f"{ns}/replay/control"


def status_key(ns: str) -> str:
    return f"{ns}/replay/status"


_decode = msgspec.json.Decoder(ReplayControl)


def parse(payload: bytes) -> tuple:
    """A bus command as a command tuple; ValueError (naming the problem) when it is not one."""
    try:
        msg = _decode.decode(payload)
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:
        raise ValueError(str(exc)) from None
    if msg.command == "seek":
        if msg.t is None or not msg.t == msg.t or abs(msg.t) == float("inf"):
            raise ValueError("seek needs a finite `t` (seconds of simulation time)")
        return ("seek", int(round(msg.t * 1e9)))
    if msg.command == "step":
        if msg.count < 1:
            raise ValueError("step `count` must be >= 1")
        return ("step", msg.count)
    return (msg.command,)


def playback_commands(play: bool, speed: float, seek_ns: int | None, rate: float) -> list[tuple]:
    """A Foxglove playback request as command tuples: the speed when it differs from the rate
    (a speed that is not a positive number is ignored), the seek, then play or pause."""
    cmds: list[tuple] = []
    if speed == speed and 0 < speed < float("inf") and abs(speed - rate) > 1e-6:
        cmds.append(("speed", float(speed)))
    if seek_ns is not None:
        cmds.append(("seek", int(seek_ns)))
    cmds.append(("resume",) if play else ("pause",))
    return cmds


KEYS = {b" ": ("toggle",), b"\x1b[C": ("step", 1), b"s": ("step", 1), b"\x1b[A": ("rate", 1.1),
        b"\x1b[B": ("rate", 1 / 1.1), b"]": ("seek_by", 1_000_000_000), b"[": ("seek_by", -1_000_000_000),
        b"0": ("seek_start",), b"q": ("quit",)}
HELP = "keys: space pause/resume, right arrow step, up/down rate, ] [ seek +-1 s, 0 start, q quit"


def parse_keys(data: bytes) -> list[tuple]:
    """Commands in a burst of key bytes (escape sequences are three bytes); others ignored."""
    out, i = [], 0
    while i < len(data):
        for n in (3, 1):
            cmd = KEYS.get(data[i:i + n])
            if cmd is not None:
                out.append(cmd)
                i += n
                break
        else:
            i += 1
    return out


class Keyboard:
    """Reads keys from a terminal stdin in cbreak mode on a thread; `close` restores it."""

    def __init__(self, on_command: Callable[[tuple], None]):
        import termios
        import tty

        self.fd = sys.stdin.fileno()
        self._saved = termios.tcgetattr(self.fd)
        tty.setcbreak(self.fd)  # keys arrive one by one, unechoed; Ctrl-C still interrupts
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(on_command,), name="replay-keys", daemon=True)
        self._thread.start()

    @staticmethod
    def available() -> bool:
        try:
            return sys.stdin is not None and sys.stdin.isatty()
        except (ValueError, OSError):
            return False

    def _run(self, on_command) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self.fd], [], [], 0.1)
            if not ready:
                continue
            data = os.read(self.fd, 32)
            if not data:
                return
            for cmd in parse_keys(data):
                on_command(cmd)

    def close(self) -> None:
        import termios

        self._stop.set()
        self._thread.join(timeout=1)
        termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)
