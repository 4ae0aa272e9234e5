"""A child of `platoon run` dies with it, at any moment, start-up included.

The coordinator names itself in PLATOON_PARENT_PID; the child asks Linux for SIGTERM when
its parent goes (prctl PR_SET_PDEATHSIG, through ctypes), checks that the parent has not
gone already (it may die before the child got this far), and keeps a watchdog thread that
notices a changed parent on any system and makes sure the process is gone DEADLINE_S
later even if its shutdown hangs (first writing every thread's stack into its log and
running what `before_forced_exit` registered, for at most LAST_WORDS_S: the recorder closes
its file there if its own shutdown never got to it). The liveliness token the children also watch is only a
second path: a forger holding a token open can no longer keep them alive.
"""
from __future__ import annotations

import os
import signal
import threading
import time

ENV_PARENT = "PLATOON_PARENT_PID"
PR_SET_PDEATHSIG = 1
POLL_S = 0.25  # how often the watchdog looks at the parent
DEADLINE_S = 8.0  # after the parent's death: time to finish cleanly (the recorder closes its file)
LAST_WORDS_S = 2.0  # then at most this for what `before_forced_exit` registered
_last_words: list = []


def before_forced_exit(fn) -> None:
    """Have the watchdog call `fn()` (from its own thread) before it ends a process whose
    shutdown hung: the last chance to leave a file complete. `fn` must be idempotent."""
    _last_words.append(fn)


def parent_death_signal(sig: int = signal.SIGTERM) -> bool:
    """Ask the kernel for `sig` when the parent dies (Linux only; False elsewhere)."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _watch(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(POLL_S)
    os.kill(os.getpid(), signal.SIGTERM)  # (again, harmlessly, after PDEATHSIG's own)
    time.sleep(DEADLINE_S)
    _say_where_it_hung()
    last = threading.Thread(target=_say_last_words, name="last words", daemon=True)
    last.start()
    last.join(LAST_WORDS_S)  # (a hook stuck on a lock held by the hung thread cannot hold the exit)
    os._exit(1)


def _say_last_words() -> None:
    for fn in _last_words:
        try:
            fn()
        except Exception:
            pass


def _say_where_it_hung() -> None:
    """Into the process's log: that its shutdown was cut short, and every thread's stack."""
    import faulthandler
    import sys

    try:
        print(f"error: still shutting down {DEADLINE_S:g} s after the coordinator (pid {os.environ.get(ENV_PARENT)}) "
              "died: ending the process; where each thread was:", file=sys.stderr, flush=True)
        faulthandler.dump_traceback(all_threads=True)
    except Exception:
        pass


def die_with_parent() -> None:
    """For a child started by the coordinator (PLATOON_PARENT_PID set): end with it."""
    try:
        parent = int(os.environ.get(ENV_PARENT, ""))
    except ValueError:
        return
    parent_death_signal()
    threading.Thread(target=_watch, args=(parent,), name="parent watchdog", daemon=True).start()
