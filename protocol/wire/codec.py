"""Encoding and validating decoding of wire messages.

A decoder never raises anything but `Rejected`, whose text says what was wrong, so a
process shell can count and report a bad message in one place and carry on.
"""
from __future__ import annotations

from typing import TypeVar

import msgspec

from platoon_sim.protocol.wire.messages import Message

M = TypeVar("M", bound=Message)

_encoder = msgspec.json.Encoder()
_decoders: dict[type, msgspec.json.Decoder] = {}


class Rejected(ValueError):
    """A message that failed validation; the text names the field and the problem."""


def encode(msg: msgspec.Struct) -> bytes:
    return _encoder.encode(msg)


def decode(data: bytes, kind: type[M]) -> M:
    dec = _decoders.get(kind)
    if dec is None:
        dec = _decoders[kind] = msgspec.json.Decoder(kind)
    try:
        return dec.decode(data)
    except (msgspec.DecodeError, msgspec.ValidationError, ValueError, TypeError) as exc:
        raise Rejected(f"{kind.__name__}: {exc}") from None


def schema(kind: type) -> dict:
    """JSON Schema of a message type, inlined for MCAP channels."""
    return msgspec.json.schema(kind)
