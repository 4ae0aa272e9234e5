"""A thread-safe MCAP writer for recordings: JSON channels, zstd/lz4/no compression,
periodic flushes, and optionally a recording split into several files (`SplitWriter`).

Chunks are closed and written out at least every `flush_interval` seconds of wall time
(even when small), so a recorder killed with SIGKILL leaves a file whose every complete
chunk is readable (`recorder.reader` reads such a file up to the cut). `close()` writes
the summary and indexes and makes a complete, indexed file.

Nothing here knows about zenoh; the recorder process feeds it.
"""
from __future__ import annotations

import json
import struct
import threading
import zlib
from pathlib import Path

import lz4.frame
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import Channel as ChannelRecord
from mcap.records import (ChunkIndex, DataEnd, Footer, Header, Metadata, MetadataIndex, Schema, Statistics,
                          SummaryOffset)
from mcap.writer import LIBRARY_IDENTIFIER, MCAP0_MAGIC, CompressionType


#: `--compression` names -> MCAP chunk compression.
COMPRESSIONS = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
#: zstd level of the chunks: on recordings' JSON level 1 is both faster (2.1 vs 3.0 us per
#: bus message) and smaller (1.88 vs 2.02 MB for a 20 s 3-robot run) than zstd's default 3.
ZSTD_LEVEL = 1


def _compressor(compression: str):
    """What compresses a chunk: lz4 as mcap's Writer does it, zstd at ZSTD_LEVEL (a
    compressor of its own per writer: they are not for concurrent use)."""
    if compression == "zstd":
        return zstandard.ZstdCompressor(level=ZSTD_LEVEL).compress
    if compression == "lz4":
        return lz4.frame.compress
    if compression == "none":
        return bytes
    raise ValueError(f"unknown compression {compression!r} (one of {', '.join(COMPRESSIONS)})")


SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"
LIBRARY = f"platoon-sim recorder; {LIBRARY_IDENTIFIER}"

class _Channel:
    """A channel's id, its message count (= the next sequence number) and its entries in
    the open chunk's message index (packed `<QQ` log time, offset pairs)."""

    __slots__ = ("id", "count", "index")

    def __init__(self, cid: int):
        self.id = cid
        self.count = 0
        self.index = bytearray()


_MESSAGE_HEAD = struct.Struct("<BQHIQQ").pack  # opcode, record length, channel, sequence, log, publish
_INDEX_ENTRY = struct.Struct("<QQ").pack
_INDEX_HEAD = struct.Struct("<BQHI").pack  # opcode, record length, channel, entries length
_CHUNK_HEAD = struct.Struct("<BQQQQI").pack  # opcode, record length, start, end, uncompressed size, crc
_NO_TIME = 1 << 64
_MESSAGE = int(Opcode.MESSAGE)


class RecordingWriter:
    """MCAP file with one JSON channel per topic; safe to call from several threads.

    The file is byte for byte what mcap's own `Writer` makes of the same calls (tested):
    chunks compressed with zstd (at ZSTD_LEVEL), lz4 or not at all, chunk CRCs, a message
    index per channel per chunk, statistics, summary with offsets, footer CRC. But a message
    costs one `struct.pack` into the open chunk instead of mcap's several Python objects and
    writes per message; schemas, channels, metadata and the summary go through mcap's own
    record classes.

    `lock` is public (re-entrant) so a caller can keep its own state consistent with
    the order messages are written in.
    """

    def __init__(self, path: str | Path, flush_interval: float = 1.0, chunk_size: int = 1 << 20,
                 compression: str = "zstd"):
        self.path = Path(path)
        self.lock = threading.RLock()
        self._compress = _compressor(compression)
        self._compression = "" if compression == "none" else compression
        self._file = open(self.path, "wb")
        self._pos = 0
        self._chunk_size = chunk_size
        self._schemas: dict[tuple[str, bytes], int] = {}
        self._schema_records: list[Schema] = []
        self._channel_records: list[ChannelRecord] = []
        self._channels: dict[str, _Channel] = {}
        self._first_seen: list[_Channel] = []  # channels in the order of their first message
        self._chunk = bytearray()  # records of the open chunk (uncompressed)
        self._in_chunk: list[_Channel] = []  # channels with messages in the open chunk, in order
        self._chunk_start = _NO_TIME
        self._chunk_end = 0
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self.message_count = 0
        self.flush_interval = float(flush_interval)
        self.flushes = 0
        self._dirty = False
        self._closed = False
        self._emit(MCAP0_MAGIC)
        self._emit(_record(Header(profile="", library=LIBRARY)))
        self._file.flush()
        self._stop = threading.Event()
        self._flusher: threading.Thread | None = None
        if self.flush_interval > 0:
            self._flusher = threading.Thread(target=self._flush_loop, name="mcap-flusher", daemon=True)
            self._flusher.start()

    def _emit(self, data: bytes | bytearray) -> None:
        self._file.write(data)
        self._pos += len(data)

    # ------------------------------------------------------------------ channels
    def register_schema(self, name: str, schema: dict | bytes | None, encoding: str = SCHEMA_ENCODING) -> int:
        """Schema id for (name, schema), registering it once. `None` = no schema (id 0)."""
        if schema is None:
            return 0
        data = schema if isinstance(schema, bytes) else json.dumps(schema, separators=(",", ":")).encode()
        with self.lock:
            sid = self._schemas.get((name, data))
            if sid is None:
                sid = len(self._schema_records) + 1
                rec = Schema(id=sid, data=data, encoding=encoding, name=name)
                self._schema_records.append(rec)
                self._chunk += _record(rec)
                self._schemas[(name, data)] = sid
                self._dirty = True
                self._maybe_finish_chunk()
            return sid

    def channel(self, topic: str, schema_name: str = "", schema: dict | bytes | None = None,
                message_encoding: str = MESSAGE_ENCODING, metadata: dict[str, str] | None = None) -> int:
        """Channel id of `topic`, registering it (and its schema) the first time it is seen."""
        with self.lock:
            return self._channel(topic, schema_name, schema, message_encoding, metadata).id

    def _channel(self, topic: str, schema_name: str, schema: dict | bytes | None,
                 message_encoding: str = MESSAGE_ENCODING, metadata: dict[str, str] | None = None) -> _Channel:
        ch = self._channels.get(topic)
        if ch is None:
            sid = self.register_schema(schema_name, schema)
            rec = ChannelRecord(id=len(self._channel_records) + 1, topic=topic, message_encoding=message_encoding,
                                schema_id=sid, metadata=dict(metadata or {}))
            self._channel_records.append(rec)
            self._chunk += _record(rec)
            ch = self._channels[topic] = _Channel(rec.id)
            self._dirty = True
            self._maybe_finish_chunk()
        return ch

    def has_channel(self, topic: str) -> bool:
        return topic in self._channels

    @property
    def counts(self) -> dict[str, int]:
        """Messages written per topic (every channel, 0 for one without messages yet)."""
        with self.lock:
            return {topic: ch.count for topic, ch in self._channels.items()}

    # ------------------------------------------------------------------ data
    def write(self, topic: str, log_time: int, publish_time: int, data: bytes,
              schema_name: str = "", schema: dict | bytes | None = None) -> None:
        """Append one message; the channel is created on first use with the given schema."""
        with self.lock:
            if self._closed:
                return
            ch = self._channels.get(topic)
            if ch is None:
                ch = self._channel(topic, schema_name, schema)
            if log_time.__class__ is not int or log_time < 0:
                log_time = max(0, int(log_time))
            if publish_time.__class__ is not int or publish_time < 0:
                publish_time = max(0, int(publish_time))
            buf = self._chunk
            index = ch.index
            if not index:
                self._in_chunk.append(ch)
                if not ch.count:
                    self._first_seen.append(ch)
            index += _INDEX_ENTRY(log_time, len(buf))
            n = ch.count
            buf += _MESSAGE_HEAD(_MESSAGE, 22 + len(data), ch.id, n & 0xFFFFFFFF, log_time, publish_time)
            buf += data
            ch.count = n + 1
            self.message_count += 1
            if log_time < self._chunk_start:
                self._chunk_start = log_time
            if log_time > self._chunk_end:
                self._chunk_end = log_time
            if len(buf) > self._chunk_size:
                self._finish_chunk()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        with self.lock:
            if self._closed:
                return
            offset = self._pos
            rec = _record(Metadata(name=name, metadata={str(k): str(v) for k, v in data.items()}))
            self._emit(rec)
            self._metadata_indexes.append(MetadataIndex(offset=offset, length=len(rec), name=name))
            self._dirty = True

    # ------------------------------------------------------------------ chunks
    def _maybe_finish_chunk(self) -> None:
        if len(self._chunk) > self._chunk_size:
            self._finish_chunk()

    def _finish_chunk(self) -> None:
        """Write the open chunk and its message indexes (a chunk without messages waits:
        its schema and channel records go into the next one, as mcap's Writer does)."""
        if not self._in_chunk:
            return
        raw = bytes(self._chunk)
        packed = self._compress(raw)
        compression = self._compression.encode()
        start = self._pos
        head = _CHUNK_HEAD(Opcode.CHUNK, 8 + 8 + 8 + 4 + 4 + len(compression) + 8 + len(packed),
                           self._chunk_start, self._chunk_end, len(raw), zlib.crc32(raw))
        self._emit(head + struct.pack("<I", len(compression)) + compression + struct.pack("<Q", len(packed)))
        self._emit(packed)
        chunk_length = self._pos - start
        offsets: dict[int, int] = {}
        indexes = bytearray()
        for ch in self._in_chunk:
            offsets[ch.id] = self._pos + len(indexes)
            indexes += _INDEX_HEAD(Opcode.MESSAGE_INDEX, 2 + 4 + len(ch.index), ch.id, len(ch.index))
            indexes += ch.index
            ch.index = bytearray()
        self._emit(indexes)
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=self._chunk_start, message_end_time=self._chunk_end, chunk_start_offset=start,
            chunk_length=chunk_length, message_index_offsets=offsets, message_index_length=len(indexes),
            compression=self._compression, compressed_size=len(packed), uncompressed_size=len(raw)))
        self._chunk = bytearray()
        self._in_chunk = []
        self._chunk_start, self._chunk_end = _NO_TIME, 0

    def _summary(self) -> bytes:
        """DataEnd, summary (schemas, channels, statistics, chunk, attachment and metadata
        indexes, offsets), footer and magic: what mcap's `Writer.finish` writes."""
        out = bytearray(_record(DataEnd(data_section_crc=0)))
        summary_start = self._pos + len(out)
        groups = ((Opcode.SCHEMA, self._schema_records), (Opcode.CHANNEL, self._channel_records),
                  (Opcode.STATISTICS, [self._statistics()]), (Opcode.CHUNK_INDEX, self._chunk_indexes),
                  (Opcode.ATTACHMENT_INDEX, []), (Opcode.METADATA_INDEX, self._metadata_indexes))
        summary = bytearray()
        offsets = []
        for opcode, records in groups:
            group_start = len(summary)
            for rec in records:
                summary += _record(rec)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + group_start,
                                         group_length=len(summary) - group_start))
        offset_start = summary_start + len(summary)
        for rec in offsets:
            summary += _record(rec)
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, offset_start), crc)
        out += summary
        out += _record(Footer(summary_start=summary_start, summary_offset_start=offset_start, summary_crc=crc))
        out += MCAP0_MAGIC
        return bytes(out)

    def _statistics(self) -> Statistics:
        n = self.message_count
        return Statistics(
            message_count=n, schema_count=len(self._schema_records), channel_count=len(self._channel_records),
            attachment_count=0, metadata_count=len(self._metadata_indexes), chunk_count=len(self._chunk_indexes),
            message_start_time=min((c.message_start_time for c in self._chunk_indexes), default=0) if n else 0,
            message_end_time=max((c.message_end_time for c in self._chunk_indexes), default=0) if n else 0,
            channel_message_counts={ch.id: ch.count for ch in self._first_seen})

    # ------------------------------------------------------------------ flushing
    def flush(self) -> None:
        """Close the current chunk (even a small one) and push everything to the OS."""
        with self.lock:
            if self._closed:
                return
            self._finish_chunk()
            self._file.flush()
            self._dirty = False
            self.flushes += 1

    def _flush_loop(self) -> None:
        while not self._stop.wait(max(0.01, self.flush_interval)):
            if self._dirty or self._in_chunk:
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
                self._finish_chunk()
                self._emit(self._summary())
            finally:
                self._file.close()

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def size(self) -> int:
        """Bytes written to the file so far (closed chunks; the open chunk is still in memory)."""
        with self.lock:
            return self._pos if not self._closed else self.path.stat().st_size

    def __enter__(self) -> "RecordingWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _record(rec) -> bytes:
    """One record serialised by mcap's own record class."""
    builder = RecordBuilder()
    rec.write(builder)
    return builder.end()
