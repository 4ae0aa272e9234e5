"""Chunk decompression with a bound, for every reader of a recording.

A chunk says how large it is uncompressed; mcap's reader hands that to zstd as a hint
only, so a 35 kB file whose chunk unpacks to 1 GB takes 1 GB of memory and minutes. Here
a chunk is refused when its claim is over MAX_CHUNK_BYTES, and decompressed as a stream
that stops one byte past the claim: a chunk that unpacks to more (or less) than it says
is damaged, found in at most MAX_CHUNK_BYTES of work. `install()` puts this in place of
mcap's own decompression, so the stream reader, the seeking reader and `integrity` all
use it.
"""
from __future__ import annotations

import zlib
from io import BytesIO

import lz4.frame
import mcap.stream_reader
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.stream_reader import CRCValidationError

MAX_CHUNK_BYTES = 256 << 20  # the recorder writes ~1 MiB chunks; one truth of 10,000 robots is ~6 MB
READ_BYTES = 1 << 20  # decompressed per step of the stream


class ChunkTooLarge(McapError):
    """A chunk whose claimed or actual uncompressed size is over the limit or untrue."""


def decompress(data: bytes, compression: str, claim: int, limit: int = MAX_CHUNK_BYTES) -> bytes:
    """The chunk's records, at most `claim` bytes (ChunkTooLarge when it is more or less)."""
    if claim > limit:
        raise ChunkTooLarge(f"a chunk claims {claim} bytes uncompressed (limit {limit})")
    if compression == "":
        out = bytes(data)
    elif compression == "zstd":
        out = _stream(zstandard.ZstdDecompressor().stream_reader(data, read_across_frames=True), claim)
    elif compression == "lz4":
        out = lz4.frame.LZ4FrameDecompressor().decompress(data, max_length=claim + 1)
    else:
        raise ChunkTooLarge(f"a chunk compressed with unknown `{compression[:40]}`")
    if len(out) != claim:
        raise ChunkTooLarge(f"a chunk claims {claim} bytes uncompressed but holds "
                            f"{'more' if len(out) > claim else len(out)}")
    return out


def _stream(reader, claim: int) -> bytes:
    parts, total = [], 0
    while total <= claim:
        part = reader.read(min(READ_BYTES, claim + 1 - total))
        if not part:
            break
        parts.append(part)
        total += len(part)
    return b"".join(parts)


def partial(data: bytes, compression: str, limit: int = MAX_CHUNK_BYTES) -> bytes:
    """As much of a cut chunk as decompresses, at most `limit` bytes (b"" when nothing does)."""
    if compression == "":
        return bytes(data[:limit])
    if compression != "zstd":
        return b""
    parts, total = [], 0
    reader = zstandard.ZstdDecompressor().stream_reader(data)
    try:
        while total < limit:
            part = reader.read(min(READ_BYTES, limit - total))
            if not part:
                break
            parts.append(part)
            total += len(part)
    except zstandard.ZstdError:
        pass
    return b"".join(parts)


def _chunk_data_stream(chunk, validate_crc: bool = False):
    data = decompress(chunk.data, chunk.compression, chunk.uncompressed_size)
    if validate_crc and chunk.uncompressed_crc != 0:
        crc = zlib.crc32(data)
        if crc != chunk.uncompressed_crc:
            raise CRCValidationError(expected=chunk.uncompressed_crc, actual=crc, record=chunk)
    return ReadDataStream(BytesIO(data)), len(data)


def install() -> None:
    """Every mcap reader in this process decompresses through `decompress`."""
    mcap.stream_reader.get_chunk_data_stream = _chunk_data_stream
