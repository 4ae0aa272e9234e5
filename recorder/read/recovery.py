"""`platoon info FILE --recover OUT`: a complete, indexed copy of everything intact in a cut or
damaged recording, read record by record as `integrity` reads it."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from mcap.records import Attachment, Channel, DataEnd, Header, Message, Metadata, Schema

from platoon_sim.recorder.read.integrity import RECORD_ERRORS, Integrity, intact_records, zstandard
from platoon_sim.recorder.read.reader import RecordingError, open_recording


@dataclass
class Recovered:
    messages: int
    chunks_dropped: int
    salvaged_from_cut_chunk: int
    integrity: Integrity


def recover(src: str | Path, dst: str | Path) -> Recovered:
    """Write `dst`, a complete and indexed MCAP file of everything intact in `src`."""
    from mcap.writer import CompressionType, Writer

    src, dst = Path(src), Path(dst)
    open_recording(src).close()  # first: a path that is no file (a symlink loop, a FIFO) is refused here
    if src.resolve() == dst.resolve():
        raise RecordingError(f"{dst}: --recover needs a new file, not the damaged one itself")
    result = Integrity(path=src, size=src.stat().st_size)
    try:
        out = open(dst, "wb")
    except OSError as exc:
        raise RecordingError(f"{dst}: cannot write: {exc.strerror or exc}") from None
    with out:
        copy = _Copy(Writer(out, compression=CompressionType.ZSTD if zstandard is not None else CompressionType.NONE))
        copy.pending.update(_summary_channels(src, copy.schemas))
        for rec in intact_records(src, result):
            copy.add(rec)
        copy.finish()
    return Recovered(copy.written, len(result.corrupt), result.salvaged, result)


class _Copy:
    """The intact records of a recording into mcap's own Writer, with ids mapped anew: a
    channel is written when its first message comes (one first defined in a corrupt chunk
    is taken from the summary section, when the file has one)."""

    def __init__(self, writer):
        self.writer = writer
        self.schemas: dict[int, Schema] = {}
        self.pending: dict[int, Channel] = {}
        self.channel_map: dict[int, int] = {}
        self.schema_map: dict[int, int] = {0: 0}
        self.seen_metadata: set[tuple] = set()
        self.written = 0
        self.started = self.in_summary = False

    def add(self, rec) -> None:
        if isinstance(rec, Header):
            self._start(rec)
            return
        self._start(None)
        if isinstance(rec, DataEnd):
            self.in_summary = True  # the summary repeats schemas and channels: already written
        elif isinstance(rec, Schema):
            self.schemas[rec.id] = rec
            if rec.id not in self.schema_map and not self.in_summary:
                self.schema_map[rec.id] = self.writer.register_schema(rec.name, rec.encoding, rec.data)
        elif isinstance(rec, Channel):
            self.pending[rec.id] = rec
        elif isinstance(rec, Message):
            self._message(rec)
        elif isinstance(rec, Metadata):
            key = (rec.name, tuple(sorted(rec.metadata.items())))
            if key not in self.seen_metadata:
                self.seen_metadata.add(key)
                self.writer.add_metadata(rec.name, dict(rec.metadata))
        elif isinstance(rec, Attachment) and not self.in_summary:
            self.writer.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)

    def _start(self, header) -> None:
        if not self.started:
            self.writer.start(**({"profile": header.profile, "library": header.library} if header else {}))
            self.started = True

    def _message(self, rec: Message) -> None:
        cid = self.channel_map.get(rec.channel_id)
        if cid is None:
            ch = self.pending.get(rec.channel_id)
            if ch is None:
                return  # its channel was in a corrupt chunk: cannot be placed
            if ch.schema_id not in self.schema_map:
                sch = self.schemas.get(ch.schema_id)
                self.schema_map[ch.schema_id] = 0 if sch is None else self.writer.register_schema(
                    sch.name, sch.encoding, sch.data)
            cid = self.channel_map[rec.channel_id] = self.writer.register_channel(
                ch.topic, ch.message_encoding, self.schema_map[ch.schema_id], dict(ch.metadata))
        self.writer.add_message(cid, rec.log_time, rec.data, rec.publish_time, rec.sequence)
        self.written += 1

    def finish(self) -> None:
        self._start(None)
        self.writer.finish()


def _summary_channels(path: Path, schemas: dict[int, Schema]) -> dict[int, Channel]:
    """Channels (and their schemas) from the summary section, when the file has a readable
    one: a channel first defined in a corrupt chunk can then still be placed."""
    from mcap.reader import SeekingReader

    try:
        with open(path, "rb") as f:
            summary = SeekingReader(f).get_summary()
    except RECORD_ERRORS:
        return {}
    if summary is None:
        return {}
    schemas.update(summary.schemas)
    return dict(summary.channels)
