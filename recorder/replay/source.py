"""What `platoon replay` plays: the chosen channels of one or more recordings, merged by
log time, read ahead on a thread.

- Channel choice: `--topics` / `--exclude` patterns, fnmatch globs or (with `--regex`)
  regular expressions that must match the whole key; each is tried on the full key and on
  the part after the recording's namespace.
- Several files are merged by `log_time`, ties in the order the files were given. Each
  file keeps its own order (the recorder's arrival order, nearly but not strictly by
  log time), so one file replays exactly as recorded.
- Reading runs ahead of the player on a thread into a bounded queue: skipping to
  `--start`, past `--end`, to a seek target or back to the start of a loop happens while
  the player waits for a due message, never while a message is late.
"""
from __future__ import annotations

import collections
import heapq
import inspect
import queue
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator, NamedTuple

from mcap.reader import SeekingReader

from platoon_sim.recorder.read.reader import iter_messages


class Item(NamedTuple):  # a tuple: made once per message on the read-ahead thread, so cheap to make
    log_ns: int
    file: int  # index of the file on the command line
    key: int  # index of the publisher
    data: bytes


@dataclass(frozen=True)
class Source:
    path: Path
    topics: dict[str, int]  # topic -> publisher index
    indexed: bool  # a complete file (summary and chunk indexes): seek through the index


def _bounds_kw(from_ns: int | None, end_ns: int | None) -> dict:
    """Time bounds for mcap's SeekingReader.iter_messages, inclusive at both ends."""
    if "starting_at" in inspect.signature(SeekingReader.iter_messages).parameters:
        return {"starting_at": from_ns, "ending_at": end_ns}
    return {"start_time": from_ns, "end_time": None if end_ns is None else end_ns + 1}  # mcap < 1.6


def _file_messages(src: Source, from_ns: int | None, end_ns: int | None) -> Iterator[tuple[str, int, bytes]]:
    """(topic, log_ns, data) of one file in file order, within [from_ns, end_ns].

    A complete file is read through its chunk indexes, so chunks wholly before `from_ns`
    or after `end_ns` are never decompressed (a seek or a late --start costs no time);
    a file cut short has none and is read from the start by `reader.iter_messages`."""
    if src.indexed and (from_ns is not None or end_ns is not None):
        with open(src.path, "rb") as f:
            for _schema, channel, msg in SeekingReader(f).iter_messages(
                    topics=list(src.topics), log_time_order=False, **_bounds_kw(from_ns, end_ns)):
                yield channel.topic, msg.log_time, msg.data
        return
    for topic, log, _pub, data in iter_messages(src.path, list(src.topics)):
        if (from_ns is None or log >= from_ns) and (end_ns is None or log <= end_ns):
            yield topic, log, data


def merged(files: list[Source], from_ns: int | None, end_ns: int | None) -> Iterator[Item]:
    """The messages of `files` with from_ns <= log <= end_ns, merged by log time."""
    def one(i: int, src: Source) -> Iterator[Item]:
        for topic, log, data in _file_messages(src, from_ns, end_ns):
            yield Item(log, i, src.topics[topic], data)

    streams = [one(i, src) for i, src in enumerate(files)]
    if len(streams) == 1:
        return streams[0]
    return heapq.merge(*streams, key=lambda m: (m.log_ns, m.file))


LOOP_END = "loop-end"  # the last message of a pass went by; the next item starts the next pass
END = "end"  # nothing more (no --loop)


class ReadAhead:
    """Fills a bounded queue with (generation, Item | LOOP_END | END) from `open_at(from_ns)`.

    `restart(from_ns)` (a seek) abandons the current pass and starts a new one at
    `from_ns`; it returns the new generation, and items of older generations still in
    the queue are to be dropped by the consumer. With `loop`, a pass that ends starts
    over from `open_at(None)` after a LOOP_END; a pass that yields nothing ends the play.

    Items cross the queue in batches of up to `batch` (a sentinel ends one at once), and
    `get` hands them out one by one from the consumer's side: one lock and one wake-up of
    the reading thread per batch rather than per message, so the two threads do not trade
    the GIL at every message the player sends.
    """

    def __init__(self, open_at: Callable[[int | None], Iterator[Item]], loop: bool, maxsize: int = 4096,
                 batch: int = 64):
        self.open_at = open_at
        self.loop = loop
        self.batch = max(1, min(batch, maxsize))
        self.q: queue.Queue = queue.Queue(maxsize=max(1, maxsize // self.batch))
        self._ready: collections.deque = collections.deque()  # the consumer's side of the current batch
        self._lock = threading.Lock()
        self._want = (0, None)  # (generation, from_ns) asked for
        self._closed = threading.Event()
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="replay-read", daemon=True)
        self._thread.start()

    def restart(self, from_ns: int | None) -> int:
        with self._lock:
            gen = self._want[0] + 1
            self._want = (gen, from_ns)
        return gen

    def get(self, timeout: float):
        """The next (generation, item), or None after `timeout` s without one (consumer thread only)."""
        if not self._ready:
            try:
                gen, items = self.q.get(timeout=timeout)
            except queue.Empty:
                return None
            self._ready.extend((gen, item) for item in items)
        return self._ready.popleft()

    def close(self) -> None:
        self._closed.set()
        self._thread.join(timeout=5)

    # ------------------------------------------------------------------ the thread
    def _current(self):
        with self._lock:
            return self._want

    def _put(self, gen: int, items: list) -> bool:
        """Queue a batch; False when the pass is to be abandoned (restart or close)."""
        while not self._closed.is_set():
            if self._current()[0] != gen:
                return False
            try:
                self.q.put((gen, items), timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def _pass(self, gen: int, from_ns: int | None) -> tuple[int, bool]:
        """One pass from `from_ns`, in batches: (messages queued, abandoned)."""
        n, items = 0, []
        for item in self.open_at(from_ns):
            items.append(item)
            n += 1
            if len(items) >= self.batch:
                if not self._put(gen, items):
                    return n, True
                items = []
        return n, bool(items) and not self._put(gen, items)

    def _run(self) -> None:
        try:
            gen, from_ns = self._current()
            while not self._closed.is_set():
                n, abandoned = self._pass(gen, from_ns)
                if not abandoned:
                    if self.loop and n:
                        abandoned = not self._put(gen, [LOOP_END])
                        from_ns = None
                    else:
                        self._put(gen, [END])
                        while not self._closed.is_set() and self._current()[0] == gen:
                            self._closed.wait(0.05)  # done until a seek
                        abandoned = True
                if abandoned and not self._closed.is_set():
                    new_gen, new_from = self._current()
                    if new_gen != gen:
                        gen, from_ns = new_gen, new_from
        except BaseException as exc:  # a file that went bad while reading: the player reports it
            self.error = exc
            try:
                self.q.put((self._current()[0], [END]), timeout=1.0)
            except queue.Full:
                pass
