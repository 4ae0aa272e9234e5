"""A recording in parts (`platoon record --split-duration/--split-size`): each part a complete
MCAP file of its own, written by a `RecordingWriter`."""
from __future__ import annotations

import threading
from pathlib import Path

from platoon_sim.recorder.record.writer import RecordingWriter


def part_path(path: str | Path, index: int) -> Path:
    """`run.mcap`, part 3 -> `run-0003.mcap` (parts count from 1)."""
    path = Path(path)
    suffix = path.suffix or ".mcap"
    return path.with_name(f"{path.stem if path.suffix else path.name}-{index:04d}{suffix}")


class SplitWriter:
    """A recording in parts `FILE-0001.mcap`, `FILE-0002.mcap`, ...: a new part starts at the
    first message whose log time is `duration_ns` or more after the part's first, or once
    the part's file has reached `max_bytes`. Every part is a complete, indexed MCAP file
    with every metadata record added so far (`recording`, `scenario`; metadata added later,
    such as `completeness`, goes into the part open at the time, i.e. the last one).

    Same interface as `RecordingWriter` as far as the recorder uses it; `counts` and
    `message_count` are over all parts. A message is never cut in two: the part it starts
    is complete, so a part can exceed `max_bytes` by the chunk that crossed the line.
    """

    def __init__(self, path: str | Path, flush_interval: float = 1.0, compression: str = "zstd",
                 duration_ns: int | None = None, max_bytes: int | None = None, chunk_size: int = 1 << 20):
        self.base = Path(path)
        self.lock = threading.RLock()
        self.duration_ns = duration_ns
        self.max_bytes = max_bytes
        self.compression = compression
        # a part closes on a whole chunk: keep chunks small against the size limit
        self.chunk_size = min(chunk_size, max(16 << 10, max_bytes // 8)) if max_bytes else chunk_size
        self._flush_interval = float(flush_interval)
        self._metadata: list[tuple[str, dict[str, str]]] = []
        self._topics: set[str] = set()
        self.counts: dict[str, int] = {}
        self.message_count = 0
        self.paths: list[Path] = []
        self._part_start: int | None = None
        self._closed = False
        self._current = self._open_part()

    @property
    def path(self) -> Path:
        return self._current.path

    @property
    def flush_interval(self) -> float:
        return self._flush_interval

    @flush_interval.setter
    def flush_interval(self, value: float) -> None:
        self._flush_interval = float(value)
        self._current.flush_interval = float(value)

    def _open_part(self) -> RecordingWriter:
        path = part_path(self.base, len(self.paths) + 1)
        w = RecordingWriter(path, flush_interval=self._flush_interval, chunk_size=self.chunk_size,
                            compression=self.compression)
        self.paths.append(path)
        for name, data in self._metadata:
            w.add_metadata(name, data)
        self._part_start = None
        return w

    def _rotate_if_due(self, log_time: int) -> None:
        w = self._current
        if not w.message_count:
            return
        late = self.duration_ns is not None and self._part_start is not None \
            and log_time - self._part_start >= self.duration_ns
        full = self.max_bytes is not None and w.size >= self.max_bytes
        if late or full:
            w.close()
            self._current = self._open_part()

    def has_channel(self, topic: str) -> bool:
        return topic in self._topics

    def write(self, topic: str, log_time: int, publish_time: int, data: bytes,
              schema_name: str = "", schema: dict | bytes | None = None) -> None:
        with self.lock:
            if self._closed:
                return
            self._rotate_if_due(log_time)
            if self._part_start is None:
                self._part_start = max(0, int(log_time))
            self._current.write(topic, log_time, publish_time, data, schema_name, schema)
            self._topics.add(topic)
            self.counts[topic] = self.counts.get(topic, 0) + 1
            self.message_count += 1

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        with self.lock:
            if self._closed:
                return
            data = {str(k): str(v) for k, v in data.items()}
            self._metadata.append((name, data))
            self._current.add_metadata(name, data)

    def flush(self) -> None:
        with self.lock:
            self._current.flush()

    def close(self) -> None:
        with self.lock:
            if self._closed:
                return
            self._closed = True
            self._current.close()

    @property
    def closed(self) -> bool:
        return self._closed
