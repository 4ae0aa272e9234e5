"""Reading recordings: messages in file order, the scenario metadata, a summary.

Works on complete files and on files cut short by a killed recorder (no summary, no
footer, maybe half a chunk at the end): everything up to the last complete record is
read, and the cut is reported as `truncated`, never raised.
"""
from __future__ import annotations

import io
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Iterator

from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, DataEnd, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from platoon_sim.protocol.errors import PlatoonError
from platoon_sim.protocol.files import NotARegularFile, regular_file
from platoon_sim.recorder.channels import LIVELINESS_SUFFIX, MAGIC, REJECTED_SUFFIX, topic_filter
from platoon_sim.recorder.read import bounded

bounded.install()  # no reader of a recording decompresses a chunk without a bound

try:  # zstd errors surface as zstandard.ZstdError on a cut chunk
    import zstandard

    _ZSTD_ERRORS: tuple = (zstandard.ZstdError,)
except ImportError:  # pragma: no cover
    _ZSTD_ERRORS = ()

#: What a record cut in the middle can raise while being parsed.
_CUT_ERRORS = (McapError, struct.error, EOFError, ValueError, UnicodeDecodeError, MemoryError,
               OverflowError, IndexError, KeyError) + _ZSTD_ERRORS


class RecordingError(PlatoonError):
    """A file that cannot be read as a recording; the text names the file and the problem."""


@dataclass
class ChannelInfo:
    id: int
    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    schema: bytes = b""
    count: int = 0


@dataclass
class RecordingSummary:
    path: Path
    channels: list[ChannelInfo]
    message_count: int
    start_ns: int | None  # smallest log_time (simulation time, ns)
    end_ns: int | None  # largest log_time
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    truncated: bool = False  # no valid footer/summary: a killed recorder
    size: int = 0

    @property
    def duration(self) -> float:
        """Simulated seconds between the first and last message."""
        if self.start_ns is None or self.end_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) / 1e9

    def channel(self, topic: str) -> ChannelInfo | None:
        for ch in self.channels:
            if ch.topic == topic:
                return ch
        return None

    def count(self, topic: str) -> int:
        ch = self.channel(topic)
        return ch.count if ch else 0

    @property
    def namespace(self) -> str | None:
        """Namespace of the run: from the recording metadata, else guessed from the topics."""
        ns = self.metadata.get("recording", {}).get("namespace")
        if ns:
            return ns
        heads = {ch.topic.split("/", 1)[0] for ch in self.channels if not ch.topic.startswith("/")}
        return heads.pop() if len(heads) == 1 else None

    @property
    def rejected_count(self) -> int:
        return sum(ch.count for ch in self.channels if ch.topic.endswith("/" + REJECTED_SUFFIX))

    @property
    def liveliness_topic(self) -> str | None:
        for ch in self.channels:
            if ch.topic.endswith("/" + LIVELINESS_SUFFIX):
                return ch.topic
        return None


# ---------------------------------------------------------------------------- opening

def open_recording(path: str | Path) -> io.BufferedReader:
    p = Path(path)
    try:
        regular_file(p)  # before opening: a FIFO would block, a device never end
    except FileNotFoundError:
        raise RecordingError(f"{p}: no such file") from None
    except NotARegularFile as exc:
        raise RecordingError(f"{exc}, not an MCAP recording") from None
    try:
        f = open(p, "rb")
    except OSError as exc:
        raise RecordingError(f"{p}: cannot open: {exc.strerror or exc}") from None
    head = f.read(len(MAGIC))
    if head != MAGIC:
        f.close()
        what = "empty file" if not head else "bad magic bytes"
        raise RecordingError(f"{p}: not an MCAP recording ({what})")
    f.seek(0)
    return f


def _records(f) -> Iterator[object]:
    """Records in file order (chunks broken up); stops quietly where the file is cut."""
    it = StreamReader(f, skip_magic=False, record_size_limit=bounded.MAX_CHUNK_BYTES).records
    while True:
        try:
            rec = next(it)
        except StopIteration:
            return
        except _CUT_ERRORS:
            return
        yield rec
        if isinstance(rec, Footer):
            return


def _complete_summary(f):
    """The file's summary section when the file is complete, else None."""
    try:
        f.seek(0, io.SEEK_END)
        size = f.tell()
        if size < 2 * len(MAGIC) + 30:
            return None
        f.seek(size - len(MAGIC))
        if f.read(len(MAGIC)) != MAGIC:
            return None
        f.seek(0)
        summary = SeekingReader(f).get_summary()
        if summary is None or summary.statistics is None:
            return None
        return summary
    except _CUT_ERRORS:
        return None
    finally:
        f.seek(0)


# ---------------------------------------------------------------------------- API

def iter_messages(path: str | Path, topics: Iterable[str] | str | None = None
                  ) -> Iterator[tuple[str, int, int, bytes]]:
    """(topic, log_time_ns, publish_time_ns, payload) in file order.

    `topics`: exact topic names or fnmatch globs; None = all. A file cut short is read
    up to its last complete chunk.
    """
    match = topic_filter(topics)
    f = open_recording(path)
    try:
        channels: dict[int, str] = {}
        for rec in _records(f):
            if isinstance(rec, Message):
                topic = channels.get(rec.channel_id)
                if topic is not None and (match is None or match(topic)):
                    yield topic, rec.log_time, rec.publish_time, rec.data
            elif isinstance(rec, Channel):
                channels[rec.id] = rec.topic
            elif isinstance(rec, DataEnd):
                return
    finally:
        f.close()


def read_metadata(path: str | Path) -> dict[str, dict[str, str]]:
    """All metadata records by name (a later record of the same name wins)."""
    f = open_recording(path)
    try:
        out: dict[str, dict[str, str]] = {}
        summary = _complete_summary(f)
        if summary is not None:
            try:
                for md in SeekingReader(f).iter_metadata():
                    out[md.name] = dict(md.metadata)
                return out
            except _CUT_ERRORS:
                out.clear()
                f.seek(0)
        for rec in _records(f):
            if isinstance(rec, Metadata):
                out[rec.name] = dict(rec.metadata)
            elif isinstance(rec, DataEnd):
                break
        return out
    finally:
        f.close()


def read_scenario(path: str | Path) -> bytes | None:
    """The resolved scenario JSON stored by the recorder, or None when there is none."""
    md = read_metadata(path).get("scenario")
    if md is None or "json" not in md:
        return None
    return md["json"].encode("utf-8")


def summary(path: str | Path) -> RecordingSummary:
    """Channels (with schema and message count), time range, metadata, truncation."""
    p = Path(path)
    f = open_recording(p)
    try:
        size = p.stat().st_size
        s = _complete_summary(f)
        if s is not None:
            stats = s.statistics
            chans = []
            for cid, ch in sorted(s.channels.items()):
                sch = s.schemas.get(ch.schema_id)
                chans.append(ChannelInfo(
                    id=cid, topic=ch.topic, message_encoding=ch.message_encoding,
                    schema_name=sch.name if sch else "", schema_encoding=sch.encoding if sch else "",
                    schema=sch.data if sch else b"", count=stats.channel_message_counts.get(cid, 0)))
            n = stats.message_count
            result = RecordingSummary(
                path=p, channels=chans, message_count=n,
                start_ns=stats.message_start_time if n else None,
                end_ns=stats.message_end_time if n else None, size=size)
            f.close()
            result.metadata = read_metadata(p)
            return result
        # cut short (or written without a summary): read it all
        schemas: dict[int, Schema] = {}
        chans_by_id: dict[int, ChannelInfo] = {}
        metadata: dict[str, dict[str, str]] = {}
        n, start, end = 0, None, None
        complete = False
        for rec in _records(f):
            if isinstance(rec, Message):
                ch = chans_by_id.get(rec.channel_id)
                if ch is not None:
                    ch.count += 1
                n += 1
                start = rec.log_time if start is None else min(start, rec.log_time)
                end = rec.log_time if end is None else max(end, rec.log_time)
            elif isinstance(rec, Channel):
                sch = schemas.get(rec.schema_id)
                chans_by_id.setdefault(rec.id, ChannelInfo(
                    id=rec.id, topic=rec.topic, message_encoding=rec.message_encoding,
                    schema_name=sch.name if sch else "", schema_encoding=sch.encoding if sch else "",
                    schema=sch.data if sch else b""))
            elif isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Metadata):
                metadata[rec.name] = dict(rec.metadata)
            elif isinstance(rec, (DataEnd, Footer)):
                complete = True
                break
        return RecordingSummary(path=p, channels=[chans_by_id[k] for k in sorted(chans_by_id)],
                                message_count=n, start_ns=start, end_ns=end, metadata=metadata,
                                truncated=not complete, size=size)
    finally:
        if not f.closed:
            f.close()
