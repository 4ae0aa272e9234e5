"""A corpus of hostile recordings, made by the test that uses it: a small valid file cut at
every record boundary, chunks that unpack to 1 GB (zip bombs), false lengths, garbage
metadata, and paths that are no files at all (FIFO, directory, symlink loop, a device)."""
from __future__ import annotations

import json
import os
import struct
from pathlib import Path

import zstandard

from platoon_sim.protocol.wire import codec
from platoon_sim.protocol.wire.messages import Event, Truth
from platoon_sim.recorder.read.integrity import Integrity, _walk
from platoon_sim.recorder.record.writer import RecordingWriter
from platoon_sim.recorder.channels import message_schema, schema_name
from platoon_sim.recorder.channels import MAGIC

GB = 1 << 30


def _s(text: str) -> bytes:
    raw = text.encode()
    return struct.pack("<I", len(raw)) + raw


def _rec(op: int, content: bytes) -> bytes:
    return bytes([op]) + struct.pack("<Q", len(content)) + content


def _map(d: dict[str, str]) -> bytes:
    body = b"".join(_s(k) + _s(v) for k, v in d.items())
    return struct.pack("<I", len(body)) + body


def _head() -> bytes:
    schema = _rec(0x03, struct.pack("<H", 1) + _s("platoon.Truth") + _s("jsonschema") + struct.pack("<I", 2) + b"{}")
    channel = _rec(0x04, struct.pack("<HH", 1, 1) + _s("t/world/truth") + _s("json") + _map({}))
    return MAGIC + _rec(0x01, _s("") + _s("hostile")) + schema + channel


def _tail() -> bytes:
    return _rec(0x0F, struct.pack("<I", 0)) + _rec(0x02, struct.pack("<QQI", 0, 0, 0)) + MAGIC


def _bomb(claim: int, content_size: bool) -> bytes:
    """A chunk whose zstd data unpacks to 1 GB of zeros, claiming `claim` bytes."""
    cctx = zstandard.ZstdCompressor(level=1, write_content_size=content_size)
    obj = cctx.compressobj(size=GB if content_size else -1)
    block = bytes(1 << 20)
    data = b"".join(obj.compress(block) for _ in range(GB >> 20)) + obj.flush()
    content = struct.pack("<QQQI", 0, 10**9, claim, 0) + _s("zstd") + struct.pack("<Q", len(data)) + data
    return _head() + _rec(0x06, content) + _tail()


def valid(path: Path) -> Path:
    """A small complete recording: truths, events, the scenario and a completeness report."""
    w = RecordingWriter(path, flush_interval=1e9, chunk_size=4096)
    for step in range(40):
        msg = Truth(step=step, t=step * 0.01, robots=[])
        w.write("t/world/truth", int(step * 1e7), 0, codec.encode(msg), schema_name(Truth), message_schema(Truth))
        if step % 10 == 0:
            ev = Event(t=step * 0.01, source="world", level="info", kind="x", message="m")
            w.write("t/events/world/0", int(step * 1e7), 0, codec.encode(ev), schema_name(Event), message_schema(Event))
            w.flush()
    w.add_metadata("scenario", {"json": json.dumps({"name": "tiny", "sim": {"duration": 0.4}})})
    w.add_metadata("completeness", {"missing": "{}", "missing_total": "0", "complete": "true"})
    w.close()
    return path


def cuts(src: Path, folder: Path) -> list[Path]:
    """`src` cut at every top-level record boundary, and 5 bytes into every record."""
    data = src.read_bytes()
    offsets = sorted({rec.offset for rec in _walk(data, Integrity(path=src, size=len(data)))})
    out = []
    for off in offsets:
        for at in (off, off + 5):
            p = folder / f"cut-{at}.mcap"
            p.write_bytes(data[:at])
            out.append(p)
    return out


def hostile(folder: Path) -> dict[str, Path]:
    """name -> path of every hostile input that is not a plain cut."""
    folder.mkdir(parents=True, exist_ok=True)
    out: dict[str, Path] = {}

    def put(name: str, data: bytes) -> None:
        out[name] = folder / f"{name}.mcap"
        out[name].write_bytes(data)

    put("bomb-claims-1GB", _bomb(GB, content_size=True))
    put("bomb-claims-4kB", _bomb(4096, content_size=False))
    put("bomb-claims-4kB-sized-frame", _bomb(4096, content_size=True))
    put("record-claims-2^62", _head() + bytes([0x05]) + struct.pack("<Q", 1 << 62) + b"x" * 64 + MAGIC)
    garbage = {"missing": "[[[[", "complete": "7", "missing_truth_steps": '"x"', "missing_total": "1e999",
               "rejected_by_key": "[" * 3000 + "]" * 3000}
    put("garbage-metadata", _head() + _rec(0x0C, _s("completeness") + _map(garbage))
        + _rec(0x0C, _s("scenario") + _map({"json": "[" * 50_000 + "]" * 50_000}))
        + _rec(0x0C, _s("recording") + _map({"contract_version": "two", "namespace": "x" * 5000})) + _tail())
    put("not-mcap", b"\x00" * 100)
    put("empty", b"")
    fifo = folder / "fifo.mcap"
    os.mkfifo(fifo)
    out["fifo"] = fifo
    (folder / "dir.mcap").mkdir()
    out["directory"] = folder / "dir.mcap"
    loop = folder / "loop.mcap"
    os.symlink(loop, loop)
    out["symlink-loop"] = loop
    dev = folder / "zero.mcap"
    os.symlink("/dev/zero", dev)
    out["device"] = dev
    return out
