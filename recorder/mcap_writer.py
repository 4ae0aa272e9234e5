"""A thread-safe MCAP writer for recordings: JSON channels, zstd chunks, periodic flushes.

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
        kinds = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
        self._mcap = Writer(self._file, chunk_size=chunk_size, compression=kinds[compression])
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

    def __enter__(self) -> "RecordingWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
