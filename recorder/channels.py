"""What the recorder's writing, reading, replay and format modules share about channels.

- Recorder-made channels (`NS/_rejected`, `NS/_liveliness`, Foxglove views under `/`) and
  `is_internal`, which tells them from the run's own.
- The JSON Schemas channels are written with (`message_schema`, inlined for viewers).
- `MAGIC`, the bytes an MCAP file starts and ends with.
- Topic patterns of the file commands (`--topics`, `--exclude`): shell globs matched with
  `fnmatch`, so `*` also crosses `/` (`robot/*` matches `robot/2/state`), or, with `--regex`,
  regular expressions matching the whole topic. This is deliberately not zenoh's key
  expression matching (`protocol.wire.keys`, where `*` is one level): a user filtering a
  file thinks in file-name globs, a subscriber in key expressions.
"""
from __future__ import annotations

import copy
import fnmatch
import functools
import re
from typing import Any, Callable, Iterable

from platoon_sim.protocol.wire import codec

MAGIC = bytes([137, 77, 67, 65, 80, 48, 13, 10])

#: Recorder-made channels live under the namespace with a leading underscore.
REJECTED_SUFFIX = "_rejected"
LIVELINESS_SUFFIX = "_liveliness"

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


def is_internal(topic: str) -> bool:
    """Channels the recorder made itself (Foxglove views, `NS/_rejected`, `NS/_liveliness`)."""
    if topic.startswith("/"):
        return True
    last = topic.rsplit("/", 1)[-1]
    return last.startswith("_")


def glob(pattern: str) -> Callable[[str], bool]:
    """A topic glob (fnmatch: `*` crosses `/`) as a predicate."""
    return lambda topic: fnmatch.fnmatchcase(topic, pattern)


def topic_filter(topics: Iterable[str] | str | None):
    if topics is None:
        return None
    pats = [topics] if isinstance(topics, str) else list(topics)
    exact = {p for p in pats if not any(c in p for c in "*?[")}
    globs = [glob(p) for p in pats if p not in exact]

    def match(topic: str) -> bool:
        return topic in exact or any(g(topic) for g in globs)

    return match


def channel_matcher(include: list[str] | None, exclude: list[str] | None, regex: bool = False):
    """match(topic, namespace) -> bool. Raises re.error for a bad regular expression."""
    def compile_all(pats):
        if not pats:
            return []
        if regex:
            return [re.compile(p).fullmatch for p in pats]
        return [glob(p) for p in pats]

    inc, exc = compile_all(include), compile_all(exclude)

    def hit(tests, topic: str, ns: str | None) -> bool:
        rel = topic[len(ns) + 1:] if ns and topic.startswith(ns + "/") else None
        return any(t(topic) or (rel is not None and t(rel)) for t in tests)

    def match(topic: str, ns: str | None) -> bool:
        return (not inc or hit(inc, topic, ns)) and not hit(exc, topic, ns)

    return match
