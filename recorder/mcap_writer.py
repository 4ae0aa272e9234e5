"""A thread-safe MCAP writer for recordings: JSON channels, zstd/lz4/no compression,
periodic flushes, and optionally a recording split into several files (`SplitWriter`).

Chunks are closed and written out at least every `flush_interval` seconds of wall time
(even when small), so a recorder killed with SIGKILL leaves a file whose every complete
chunk is readable (`recorder.reader` reads such a file up to the cut). `close()` writes
the summary and indexes and makes a complete, indexed file.

Nothing here knows about zenoh; the recorder process feeds it.
"""
from __future__ import annotations

import copy
import functools
import json
import threading
import time
from pathlib import Path
from typing import Any

from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

#: `--compression` names -> MCAP chunk compression.
COMPRESSIONS = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}

from protocol import codec

#: Recorder-made channels live under the namespace with a leading underscore.
REJECTED_SUFFIX = "_rejected"
LIVELINESS_SUFFIX = "_liveliness"

SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"
LIBRARY = f"platoon-sim recorder; {LIBRARY_IDENTIFIER}"

#: Schema of the `NS/_rejected` channel: what arrived, where, and why it was refused.
REJECTED_SCHEMA: dict = {
    "title": "platoon.Rejected",
    "description": "A message that arrived on the bus but failed validation against its type",
    "type": "object",
    "properties": {
        "key": {"type": "string", "description": "key expression the message arrived on"},
        "reason": {"type": "string", "description": "why it was rejected"},
        "payload": {"type": "string", "description": "the raw payload, decoded as UTF-8 with replacement"},
    },
    "required": ["key", "reason", "payload"],
}

#: Schema of the `NS/_liveliness` channel: liveliness tokens appearing and disappearing.
LIVELINESS_SCHEMA: dict = {
    "title": "platoon.Liveliness",
    "description": "A liveliness token under NS/alive/** appeared (alive=true) or disappeared",
    "type": "object",
    "properties": {
        "t": {"type": "number", "description": "simulation time when the change was seen [s]"},
        "key": {"type": "string", "description": "the token's key expression"},
        "role": {"type": "string", "description": "world, robot, recorder, coordinator, ..."},
        "id": {"type": "string", "description": "the id part of the key (robot id, or 0)"},
        "alive": {"type": "boolean"},
    },
    "required": ["t", "key", "role", "id", "alive"],
}

#: Schema of a channel on a key without a known message type: any JSON.
PERMISSIVE_SCHEMA: dict = {}


def inline_json_schema(schema: dict) -> dict:
    """Resolve local `#/$defs/...` references in place, so the top level is the object itself.

    msgspec returns `{"$ref": "#/$defs/Pose", "$defs": {...}}`; viewers such as Foxglove
    read a self-contained object schema more reliably. Recursive types are left as refs.
    """
    defs = schema.get("$defs", {})

    def resolve(node: Any, stack: tuple[str, ...]) -> Any:
        if isinstance(node, dict):
            ref = node.get("$ref")
            if isinstance(ref, str) and ref.startswith("#/$defs/"):
                name = ref[len("#/$defs/"):]
                if name in defs and name not in stack:
                    merged = {k: v for k, v in node.items() if k != "$ref"}
                    out = resolve(copy.deepcopy(defs[name]), stack + (name,))
                    out.update(resolve(merged, stack))
                    return out
            return {k: resolve(v, stack) for k, v in node.items() if k != "$defs"}
        if isinstance(node, list):
            return [resolve(v, stack) for v in node]
        return node

    out = resolve({k: v for k, v in schema.items() if k != "$defs"}, ())
    if _has_ref(out):  # a recursive type: keep the definitions the refs point to
        out["$defs"] = defs
    return out


def _has_ref(node: Any) -> bool:
    if isinstance(node, dict):
        return "$ref" in node or any(_has_ref(v) for v in node.values())
    if isinstance(node, list):
        return any(_has_ref(v) for v in node)
    return False


@functools.lru_cache(maxsize=None)
def message_schema(kind: type) -> dict:
    """The JSON Schema of a wire message type (protocol.codec.schema), inlined. Cached: do not mutate."""
    return inline_json_schema(codec.schema(kind))


def schema_name(kind: type) -> str:
    return f"platoon.{kind.__name__}"


class RecordingWriter:
    """MCAP file with one JSON channel per topic; safe to call from several threads.

    `lock` is public (re-entrant) so a caller can keep its own state consistent with
    the order messages are written in.
    """

    def __init__(self, path: str | Path, flush_interval: float = 1.0, chunk_size: int = 1 << 20,
                 compression: str = "zstd"):
        self.path = Path(path)
        self.lock = threading.RLock()
        self._file = open(self.path, "wb")
        self._mcap = Writer(self._file, chunk_size=chunk_size, compression=COMPRESSIONS[compression])
        self._mcap.start(profile="", library=LIBRARY)
        self._file.flush()
        self._schemas: dict[tuple[str, bytes], int] = {}
        self._channels: dict[str, int] = {}
        self._sequence: dict[int, int] = {}
        self.counts: dict[str, int] = {}
        self.message_count = 0
        self.flush_interval = float(flush_interval)
        self.flushes = 0
        self._dirty = False
        self._closed = False
        self._stop = threading.Event()
        self._flusher: threading.Thread | None = None
        if self.flush_interval > 0:
            self._flusher = threading.Thread(target=self._flush_loop, name="mcap-flusher", daemon=True)
            self._flusher.start()

    # ------------------------------------------------------------------ channels
    def register_schema(self, name: str, schema: dict | bytes | None, encoding: str = SCHEMA_ENCODING) -> int:
        """Schema id for (name, schema), registering it once. `None` = no schema (id 0)."""
        if schema is None:
            return 0
        data = schema if isinstance(schema, bytes) else json.dumps(schema, separators=(",", ":")).encode()
        with self.lock:
            sid = self._schemas.get((name, data))
            if sid is None:
                sid = self._mcap.register_schema(name=name, encoding=encoding, data=data)
                self._schemas[(name, data)] = sid
                self._dirty = True
            return sid

    def channel(self, topic: str, schema_name: str = "", schema: dict | bytes | None = None,
                message_encoding: str = MESSAGE_ENCODING, metadata: dict[str, str] | None = None) -> int:
        """Channel id of `topic`, registering it (and its schema) the first time it is seen."""
        with self.lock:
            cid = self._channels.get(topic)
            if cid is None:
                sid = self.register_schema(schema_name, schema)
                cid = self._mcap.register_channel(topic=topic, message_encoding=message_encoding,
                                                  schema_id=sid, metadata=dict(metadata or {}))
                self._channels[topic] = cid
                self.counts.setdefault(topic, 0)
                self._dirty = True
            return cid

    def has_channel(self, topic: str) -> bool:
        return topic in self._channels

    # ------------------------------------------------------------------ data
    def write(self, topic: str, log_time: int, publish_time: int, data: bytes,
              schema_name: str = "", schema: dict | bytes | None = None) -> None:
        """Append one message; the channel is created on first use with the given schema."""
        with self.lock:
            if self._closed:
                return
            cid = self._channels.get(topic)
            if cid is None:
                cid = self.channel(topic, schema_name, schema)
            seq = self._sequence.get(cid, 0)
            self._sequence[cid] = seq + 1
            self._mcap.add_message(channel_id=cid, log_time=max(0, int(log_time)), data=data,
                                   publish_time=max(0, int(publish_time)), sequence=seq & 0xFFFFFFFF)
            self.counts[topic] = self.counts.get(topic, 0) + 1
            self.message_count += 1
            self._dirty = True

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        with self.lock:
            if self._closed:
                return
            self._mcap.add_metadata(name, {str(k): str(v) for k, v in data.items()})
            self._dirty = True

    # ------------------------------------------------------------------ flushing
    def flush(self) -> None:
        """Close the current chunk (even a small one) and push everything to the OS."""
        with self.lock:
            if self._closed:
                return
            self._mcap.flush()
            self._file.flush()
            self._dirty = False
            self.flushes += 1

    def _flush_loop(self) -> None:
        while not self._stop.wait(max(0.01, self.flush_interval)):
            if self._dirty:
                try:
                    self.flush()
                except Exception:  # disk full, closed under us: close() will report
                    return

    def close(self) -> None:
        """Write summary, indexes and footer; the file is then complete. Idempotent."""
        self._stop.set()
        if self._flusher is not None and self._flusher is not threading.current_thread():
            self._flusher.join(timeout=5)
        with self.lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._mcap.finish()
            finally:
                self._file.close()

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def size(self) -> int:
        """Bytes written to the file so far (closed chunks; the open chunk is still in memory)."""
        with self.lock:
            return self._file.tell() if not self._closed else self.path.stat().st_size

    def __enter__(self) -> "RecordingWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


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
