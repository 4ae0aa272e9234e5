"""A live view of a run (or a replay) for Foxglove: the official `foxglove-sdk` WebSocket
server, fed with the same JSON channels, schemas and log times as the recording.

- `parse_address("8765")`, `parse_address("0.0.0.0:8765")` -> (host, port), for `--foxglove`.
- `LiveView(host, port)`: the server (its own SDK context, so nothing else in the process
  logs to it) with the Time capability; `log(topic, log_ns, data, schema_name, schema)`
  puts one message on a channel (advertised on first use) and moves the server's time to
  the simulation time of the newest message.
- `Tee(writer, view)`: a recording writer that also shows what it writes (the recorder).
- `Feed(view, namespace)`: wire messages as they are replayed, shown with the derived
  `/foxglove/*` channels made anew (the replay).

The SDK is imported only when a live view is asked for.
"""
from __future__ import annotations

import argparse
import json

from platoon_sim.protocol.wire import codec
from platoon_sim.protocol.wire.keys import Keys
from platoon_sim.recorder.formats.foxglove import DERIVED_FROM, FoxgloveDeriver
from platoon_sim.recorder.channels import PERMISSIVE_SCHEMA, message_schema, schema_name

DEFAULT_HOST = "127.0.0.1"


def parse_address(text: str) -> tuple[str, int]:
    """`[HOST:]PORT` of `--foxglove` (host default 127.0.0.1; port 0 = any free port)."""
    host, _, port = str(text).rpartition(":")
    host = host.strip("[]") or DEFAULT_HOST
    try:
        number = int(port)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--foxglove wants [HOST:]PORT, got {text!r}") from None
    if not 0 <= number <= 65535:
        raise argparse.ArgumentTypeError(f"--foxglove port must be 0-65535, got {number}")
    return host, number


def add_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--foxglove", type=parse_address, default=None, metavar="[HOST:]PORT",
                        help="serve the run live to Foxglove over its WebSocket protocol on HOST:PORT "
                             "(host default 127.0.0.1; open ws://HOST:PORT in Foxglove)")


class LiveView:
    """A Foxglove WebSocket server showing JSON channels; thread-safe as the SDK is."""

    def __init__(self, host: str, port: int, name: str = "platoon-sim"):
        import foxglove
        from foxglove.websocket import Capability

        self._foxglove = foxglove
        self.context = foxglove.Context()
        self.server = foxglove.start_server(name=name, host=host, port=port, context=self.context,
                                            capabilities=[Capability.Time])
        self.host, self.port = host, self.server.port
        self._channels: dict[str, object] = {}
        self._time = -1

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def _channel(self, topic: str, name: str, schema: dict | None):
        ch = self._channels.get(topic)
        if ch is None:
            data = json.dumps(schema, separators=(",", ":")).encode() if schema else b""
            ch = self._channels[topic] = self._foxglove.Channel(
                topic, message_encoding="json", context=self.context,
                schema=self._foxglove.Schema(name=name or "json", encoding="jsonschema", data=data))
        return ch

    def log(self, topic: str, log_ns: int, data: bytes, name: str = "", schema: dict | None = None) -> None:
        self._channel(topic, name, schema).log(data, log_time=max(0, int(log_ns)))
        if log_ns > self._time:
            self._time = int(log_ns)
            self.server.broadcast_time(self._time)

    def close(self) -> None:
        try:
            self.server.stop()
        except Exception:
            pass


class Tee:
    """A recording writer that also puts every message it writes on a `LiveView`; all else
    (locks, metadata, counts, close) is the writer's own."""

    def __init__(self, writer, view: LiveView):
        self._writer = writer
        self.view = view

    def __getattr__(self, name):
        return getattr(self._writer, name)

    def __setattr__(self, name, value):
        if name in ("_writer", "view"):
            object.__setattr__(self, name, value)
        else:
            setattr(self._writer, name, value)

    def write(self, topic: str, log_time: int, publish_time: int, data: bytes,
              schema_name: str = "", schema: dict | bytes | None = None) -> None:
        self._writer.write(topic, log_time, publish_time, data, schema_name, schema)
        self.view.log(topic, log_time, data, schema_name, schema if isinstance(schema, dict) else None)

    def close(self) -> None:
        try:
            self._writer.close()
        finally:
            self.view.close()


class Feed:
    """Replayed wire messages on a `LiveView`, with their derived `/foxglove/*` channels.

    The recording's own `/foxglove/*` channels are not shown (they are made anew here, so a
    file recorded with `--no-foxglove` shows the robots too). Not thread-safe."""

    def __init__(self, view: LiveView, namespace: str):
        self.view = view
        self.keys = Keys(namespace)
        self.deriver = FoxgloveDeriver(self.keys)
        self._types: dict[str, type | None] = {}

    def __call__(self, key: str, log_ns: int, data: bytes) -> None:
        if key.startswith(("foxglove/", "/foxglove/")):
            return
        if key not in self._types:
            self._types[key] = self.keys.message_type(key)
        kind = self._types[key]
        if kind is None:
            self.view.log(key, log_ns, data, "json", PERMISSIVE_SCHEMA)
            return
        self.view.log(key, log_ns, data, schema_name(kind), message_schema(kind))
        if kind in DERIVED_FROM:
            try:
                msg = codec.decode(data, kind)
            except codec.Rejected:
                return
            for d in self.deriver.derive(key, msg):
                self.view.log(d.topic, log_ns, d.data, d.schema_name, d.schema)
