"""What is damaged or missing in a recording, and a repaired copy of what is intact.

`check(path)` walks the file record by record (without trusting its index) and finds:

- a **cut** end: no footer and closing magic (a killed recorder, a copy cut short), with
  the byte and the simulation time up to which the file reads;
- **corrupt chunks**: a chunk whose records fail their CRC, do not decompress or do not
  parse, with its position, its simulation-time range and, from the message indexes
  written after it, how many messages of which channel it held;
- other damage: a data-section or summary CRC that does not match, bytes that are not
  MCAP records;
- **steps missing** on a channel: every wire message carries its control step, so a
  channel of per-step messages (truth, a robot's sensors, state or v1 cmd, pose,
  status) that skips steps has lost messages, whatever the cause (the bus, a late robot
  in real time, a corrupt chunk).

`recover(src, dst)` writes a new, complete and indexed file from every record that
passed those checks: the messages of intact chunks, the complete records of a cut last
chunk, schemas, channels and metadata. A corrupt chunk is dropped whole: once its CRC
fails no message in it can be trusted.
"""
from __future__ import annotations

import io
import mmap
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import msgspec
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (Channel, Chunk, DataEnd, Footer, Message, MessageIndex)
from mcap.stream_reader import StreamReader, breakup_chunk

from platoon_sim.recorder.read.reader import open_recording

from platoon_sim.recorder.channels import MAGIC, is_internal
from platoon_sim.recorder.read import bounded

try:
    import zstandard
except ImportError:  # pragma: no cover
    zstandard = None

_KNOWN_OPCODES = {int(op) for op in Opcode}
RECORD_ERRORS = (Exception,)  # damaged bytes can make the record parsers raise anything


class _Step(msgspec.Struct):
    step: int | None = None


_step_decoder = msgspec.json.Decoder(_Step)
#: channels of one message per control step (contract v1 and v2). Not the clock: since
#: v2 it is sent only every few steps (progress only; its losses are in the recorder's
#: `completeness` metadata, counted against the world's end-of-run summary)
STEPPED = ("/world/truth", "/sensors", "/state", "/cmd", "/pose", "/status")


def _per_step(topic: str) -> bool:
    return not is_internal(topic) and (topic.endswith("/world/truth")
                                       or ("/robot/" in topic and topic.endswith(STEPPED)))


# ---------------------------------------------------------------------------- results

@dataclass
class ChunkDamage:
    index: int  # position among the file's chunks, from 0
    offset: int  # byte offset of the chunk record
    start_ns: int  # simulation-time range of its messages (log_time)
    end_ns: int
    reason: str
    lost: dict[str, int] = field(default_factory=dict)  # topic (or channel id) -> messages it held

    @property
    def lost_messages(self) -> int | None:
        return sum(self.lost.values()) if self.lost else None

    def line(self) -> str:
        held = self.lost_messages
        what = f"; {held} message(s) lost" if held is not None else ""
        return (f"chunk {self.index} at byte {self.offset} (t = {self.start_ns / 1e9:.3f} .. "
                f"{self.end_ns / 1e9:.3f} s) {self.reason}{what}")


@dataclass
class StepGaps:
    topic: str
    first: int
    last: int
    seen: int
    missing: list[tuple[int, int]]  # inclusive ranges of steps not in the file

    @property
    def count(self) -> int:
        return sum(b - a + 1 for a, b in self.missing)

    def ranges(self, limit: int = 4) -> str:
        parts = [f"{a}" if a == b else f"{a}-{b}" for a, b in self.missing[:limit]]
        more = f", ... ({len(self.missing) - limit} more ranges)" if len(self.missing) > limit else ""
        return ", ".join(parts) + more

    def line(self) -> str:
        return f"{self.topic}: {self.count} step(s) missing of {self.first}..{self.last} ({self.ranges()})"


@dataclass
class Integrity:
    path: Path
    size: int
    chunks: int = 0
    messages: int = 0  # messages that read back intact
    end_ns: int | None = None  # largest log_time read intact
    cut_at: int | None = None  # byte where the readable data ends when the file is cut
    cut_reason: str = ""
    salvaged: int = 0  # messages read from the complete records of a cut last chunk
    corrupt: list[ChunkDamage] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)  # other damage, one line each
    gaps: list[StepGaps] = field(default_factory=list)

    @property
    def cut(self) -> bool:
        return self.cut_at is not None

    @property
    def damaged(self) -> bool:
        """The file itself is damaged (cut, corrupt chunks, bad CRCs); gaps alone are not."""
        return self.cut or bool(self.corrupt) or bool(self.problems)

    @property
    def state(self) -> str:
        if self.corrupt or self.problems:
            return "damaged"
        return "cut" if self.cut else "intact"

    def lines(self) -> list[str]:
        """Everything found, one line each (empty: intact, nothing missing)."""
        return self.damage_lines() + [f"missing: {g.line()}" for g in self.gaps]

    def damage_lines(self) -> list[str]:
        """The damage to the file itself, one line each."""
        out = []
        if self.cut:
            upto = "-" if self.end_ns is None else f"{self.end_ns / 1e9:.3f} s"
            out.append(f"cut: {self.cut_reason} at byte {self.cut_at} of {self.size}; "
                       f"it reads up to t = {upto} (`platoon info {self.path} --recover OUT` writes a complete copy)")
        out += [f"corrupt: {c.line()}" for c in self.corrupt]
        out += [f"damaged: {p}" for p in self.problems]
        return out

    def summary_line(self) -> str:
        """The first damage, for a refusing command's one line."""
        lines = self.damage_lines()
        if not lines:
            return "intact"
        more = f" (and {len(lines) - 1} more: `platoon info {self.path}`)" if len(lines) > 1 else ""
        return lines[0] + more

    def to_json(self) -> dict:
        return {
            "state": self.state, "chunks": self.chunks, "messages_intact": self.messages,
            "cut": None if not self.cut else {"at_byte": self.cut_at, "reason": self.cut_reason,
                                              "reads_up_to_s": None if self.end_ns is None else self.end_ns / 1e9},
            "corrupt_chunks": [{"index": c.index, "offset": c.offset, "start_s": c.start_ns / 1e9,
                                "end_s": c.end_ns / 1e9, "reason": c.reason, "lost": c.lost} for c in self.corrupt],
            "problems": self.problems,
            "steps_missing": [{"topic": g.topic, "first": g.first, "last": g.last, "seen": g.seen,
                               "missing": g.count, "ranges": [list(r) for r in g.missing]} for g in self.gaps],
        }


# ---------------------------------------------------------------------------- walking

@dataclass
class _Record:
    offset: int
    opcode: int
    content: bytes  # may be short when `cut`
    cut: bool = False


def _walk(data, result: Integrity) -> Iterator[_Record]:
    """Top-level records in file order; sets result.cut_* where the file ends early."""
    size = len(data)
    pos = len(MAGIC)
    while True:
        if pos >= size:
            result.cut_at, result.cut_reason = pos, "the file ends without a footer"
            return
        if pos + 9 > size:
            result.cut_at, result.cut_reason = pos, "the file ends inside a record header"
            return
        opcode = data[pos]
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        if opcode not in _KNOWN_OPCODES:
            result.problems.append(f"bytes at {pos} are not an MCAP record (opcode {opcode:#04x}); "
                                   "nothing after them can be read (`--recover` keeps what is before)")
            return
        end = pos + 9 + length
        if end > size and data[size - len(MAGIC):] == MAGIC and size - pos > 9 + len(MAGIC):
            # the file ends as a complete one does: this length is damaged, not the file short
            result.problems.append(f"the record at byte {pos} claims {length} bytes, past the end of the file; "
                                   "nothing after it can be read (`--recover` keeps what is before)")
            return
        if end > size:
            yield _Record(pos, opcode, data[pos + 9:size], cut=True)
            name = Opcode(opcode).name.lower().replace("_", " ")
            result.cut_at, result.cut_reason = pos, f"the file ends inside a {name} record"
            return
        yield _Record(pos, opcode, data[pos + 9:end])
        if opcode == Opcode.FOOTER:
            if data[end:end + len(MAGIC)] != MAGIC:
                result.cut_at, result.cut_reason = end, "the closing magic bytes are missing"
            return
        pos = end


def _parse(rec: _Record):
    """The mcap record object of a complete top-level record."""
    raw = bytes([rec.opcode]) + struct.pack("<Q", len(rec.content)) + rec.content
    return next(iter(StreamReader(io.BytesIO(raw), skip_magic=True, emit_chunks=True).records))


def _chunk_records(chunk: Chunk) -> list:
    """The records inside a chunk, CRC checked; raises on any damage."""
    return breakup_chunk(chunk, validate_crc=True)


def _partial_chunk(content: bytes) -> list:
    """The complete records at the start of a chunk cut by the end of the file (no CRC
    to check them against: the chunk's CRC covers the whole of it)."""
    try:
        stream = ReadDataStream(io.BytesIO(content))
        start, end, _size, _crc = stream.read8(), stream.read8(), stream.read8(), stream.read4()
        compression = stream.read_prefixed_string()
        stream.read8()
        rest = content[stream.count:]
    except RECORD_ERRORS:
        return []
    raw = bounded.partial(rest, compression)
    records, pos = [], 0
    while pos + 9 <= len(raw):
        (length,) = struct.unpack_from("<Q", raw, pos + 1)
        if pos + 9 + length > len(raw):
            break
        try:
            records += breakup_chunk(Chunk(compression="", data=raw[pos:pos + 9 + length], message_start_time=start,
                                           message_end_time=end, uncompressed_crc=0,
                                           uncompressed_size=9 + length))
        except RECORD_ERRORS:
            break
        pos += 9 + length
    return records


def intact_records(path: Path, result: Integrity) -> Iterator[object]:
    """Every intact record (chunks broken up) in file order, filling `result` with damage."""
    f = open_recording(path)
    try:
        size = path.stat().st_size
        if size <= len(MAGIC):
            result.cut_at, result.cut_reason = size, "the file ends after the magic bytes"
            return
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as data:
            channels: dict[int, str] = {}
            damaged: ChunkDamage | None = None  # the last chunk, while its message indexes follow
            for rec in _walk(data, result):
                if rec.opcode == Opcode.CHUNK:
                    inner, damaged = _chunk_contents(rec, result)
                    for r in inner:
                        if isinstance(r, Channel):
                            channels[r.id] = r.topic
                        yield r
                elif not rec.cut:
                    obj, damaged = _top_level(rec, data, result, channels, damaged)
                    if obj is not None:
                        yield obj
    finally:
        f.close()


def _chunk_contents(rec, result: Integrity) -> tuple[list, ChunkDamage | None]:
    """A chunk's records (what can be salvaged of a cut last one), or none and its damage."""
    index = result.chunks
    result.chunks += 1
    if rec.cut:
        inner = _partial_chunk(rec.content)
        result.salvaged = sum(isinstance(r, Message) for r in inner)
        return inner, None
    try:
        chunk = _parse(rec)
    except RECORD_ERRORS as exc:
        damaged = ChunkDamage(index, rec.offset, 0, 0, f"has an unreadable header ({exc})")
        result.corrupt.append(damaged)
        return [], damaged
    try:
        return _chunk_records(chunk), None
    except RECORD_ERRORS as exc:
        why = ("fails its CRC" if "crc" in str(exc).lower()
               else f"does not decompress or parse ({type(exc).__name__}: {exc})")
        damaged = ChunkDamage(index, rec.offset, chunk.message_start_time, chunk.message_end_time, why)
        result.corrupt.append(damaged)
        return [], damaged


def _top_level(rec, data, result: Integrity, channels: dict[int, str], damaged: ChunkDamage | None):
    """A record outside chunks: (the record or None, the damaged chunk its indexes still describe)."""
    try:
        obj = _parse(rec)
    except RECORD_ERRORS as exc:
        result.problems.append(f"record at byte {rec.offset} does not parse ({exc})")
        return None, damaged
    if isinstance(obj, MessageIndex):
        if damaged is not None:
            topic = channels.get(obj.channel_id, f"channel {obj.channel_id}")
            damaged.lost[topic] = damaged.lost.get(topic, 0) + len(obj.records)
        return None, damaged
    if isinstance(obj, Channel):
        channels[obj.id] = obj.topic
    if isinstance(obj, DataEnd):
        if obj.data_section_crc and zlib.crc32(data[:rec.offset]) != obj.data_section_crc:
            result.problems.append("the data section's CRC does not match")
    if isinstance(obj, Footer):
        if obj.summary_crc and obj.summary_start:
            covered = data[obj.summary_start:rec.offset + 1 + 8 + 16]
            if zlib.crc32(covered) != obj.summary_crc:
                result.problems.append("the summary section's CRC does not match "
                                       "(its index and counts cannot be trusted)")
    return obj, None


# ---------------------------------------------------------------------------- API

def _missing(steps: set[int]) -> tuple[int, int, list[tuple[int, int]]]:
    """(first, last, missing ranges) of a set of steps, counted from step 0."""
    ordered = sorted(steps)
    out, expect = [], 0
    for s in ordered:
        if s > expect:
            out.append((expect, s - 1))
        expect = s + 1
    return 0, ordered[-1], out


def check(path: str | Path, steps: bool = True) -> Integrity:
    """Integrity of the recording at `path` (RecordingError when it is not MCAP at all)."""
    p = Path(path)
    open_recording(p).close()  # RecordingError for a missing / non-MCAP file
    result = Integrity(path=p, size=p.stat().st_size)
    topics: dict[int, str] = {}
    seen: dict[str, set[int]] = {}
    unstepped: set[str] = set()
    for rec in intact_records(p, result):
        if isinstance(rec, Channel):
            topics[rec.id] = rec.topic
        elif isinstance(rec, Message):
            result.messages += 1
            result.end_ns = rec.log_time if result.end_ns is None else max(result.end_ns, rec.log_time)
            topic = topics.get(rec.channel_id)
            if not steps or topic is None or topic in unstepped:
                continue
            if not _per_step(topic):
                unstepped.add(topic)
                continue
            try:
                step = _step_decoder.decode(rec.data).step
            except (msgspec.DecodeError, msgspec.ValidationError):
                step = None
            if step is None or step < 0:
                unstepped.add(topic)
                seen.pop(topic, None)
                continue
            seen.setdefault(topic, set()).add(step)
    for c in result.corrupt:  # name the channels of the lost messages (channel records may come later)
        c.lost = {topics.get(int(k.split()[-1]), k) if k.startswith("channel ") else k: n for k, n in c.lost.items()}
    for topic in sorted(seen):
        first, last, missing = _missing(seen[topic])
        if missing:
            result.gaps.append(StepGaps(topic, first, last, len(seen[topic]), missing))
    return result
