"""Helpers shared by the recorder tests (free ports, zenoh sessions, subprocesses, a tiny
JSON Schema checker), plus tests of the helpers themselves."""
from __future__ import annotations

import json
import math
import os
import socket
import subprocess
import sys

import zenoh

from platoon_sim.protocol.runtime.bus import BusOptions
from tests.conftest import ROOT, free_port, wait_for, wait_liveliness  # noqa: F401 (re-exported)

PYTHON = sys.executable


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def open_session(listen: list[str] = (), connect: list[str] = ()) -> zenoh.Session:
    """A peer session with scouting off and explicit endpoints."""
    return zenoh.open(BusOptions(listen=listen, connect=connect).zenoh_config())


def child_env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    for name in ("PLATOON_ZENOH_CONNECT", "PLATOON_ZENOH_LISTEN", "PLATOON_NAMESPACE", "PLATOON_ZENOH_CONFIG"):
        env.pop(name, None)
    return env


def start_module(module: str, *args: str) -> subprocess.Popen:
    """`python -m module args...` from the repo root, output captured."""
    return subprocess.Popen([PYTHON, "-m", module, *args], cwd=ROOT, env=child_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def run_module(module: str, *args: str, timeout: float = 15.0) -> subprocess.CompletedProcess:
    return subprocess.run([PYTHON, "-m", module, *args], cwd=ROOT, env=child_env(),
                          capture_output=True, text=True, timeout=timeout)




# ---------------------------------------------------------------- a tiny JSON Schema checker
# (no jsonschema package among the dependencies: this covers the keywords our schemas use)

KNOWN_KEYWORDS = {"type", "title", "description", "properties", "required", "items", "enum", "const",
                  "anyOf", "oneOf", "default", "minimum", "maximum", "$comment", "additionalProperties",
                  "format", "$schema", "$id", "examples", "contentEncoding"}
TYPES = {"object", "array", "string", "number", "integer", "boolean", "null"}


def check_schema(schema, path: str = "$") -> None:
    """Raise AssertionError if `schema` is not a well-formed (self-contained) JSON Schema."""
    assert isinstance(schema, dict), f"{path}: schema must be an object"
    unknown = set(schema) - KNOWN_KEYWORDS
    assert not unknown, f"{path}: unexpected keywords {unknown}"
    if "type" in schema:
        types = schema["type"] if isinstance(schema["type"], list) else [schema["type"]]
        assert all(t in TYPES for t in types), f"{path}: bad type {schema['type']!r}"
    if "properties" in schema:
        assert isinstance(schema["properties"], dict), f"{path}: properties must be an object"
        for name, sub in schema["properties"].items():
            check_schema(sub, f"{path}.{name}")
    if "required" in schema:
        assert isinstance(schema["required"], list) and all(isinstance(r, str) for r in schema["required"])
        assert set(schema["required"]) <= set(schema.get("properties", {})), f"{path}: required not in properties"
    if "items" in schema:
        check_schema(schema["items"], f"{path}[]")
    for key in ("anyOf", "oneOf"):
        if key in schema:
            assert isinstance(schema[key], list) and schema[key]
            for i, sub in enumerate(schema[key]):
                check_schema(sub, f"{path}.{key}[{i}]")
    if "enum" in schema:
        assert isinstance(schema["enum"], list) and schema["enum"], f"{path}: empty enum"


def _type_ok(value, t: str) -> bool:
    if t == "object":
        return isinstance(value, dict)
    if t == "array":
        return isinstance(value, list)
    if t == "string":
        return isinstance(value, str)
    if t == "boolean":
        return isinstance(value, bool)
    if t == "integer":
        return isinstance(value, int) and not isinstance(value, bool)
    if t == "number":
        return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if t == "null":
        return value is None
    return False


def validate(value, schema, path: str = "$") -> None:
    """Raise AssertionError if `value` does not conform to `schema` (the subset above)."""
    if "type" in schema:
        types = schema["type"] if isinstance(schema["type"], list) else [schema["type"]]
        assert any(_type_ok(value, t) for t in types), f"{path}: {value!r} is not {schema['type']}"
    if "enum" in schema:
        assert value in schema["enum"], f"{path}: {value!r} not in {schema['enum']}"
    if "const" in schema:
        assert value == schema["const"], f"{path}: {value!r} != {schema['const']!r}"
    if "minimum" in schema:
        assert value >= schema["minimum"], f"{path}: {value} < {schema['minimum']}"
    if "maximum" in schema:
        assert value <= schema["maximum"], f"{path}: {value} > {schema['maximum']}"
    if isinstance(value, dict):
        for name in schema.get("required", []):
            assert name in value, f"{path}: missing required `{name}`"
        for name, sub in schema.get("properties", {}).items():
            if name in value:
                validate(value[name], sub, f"{path}.{name}")
    if isinstance(value, list) and "items" in schema:
        for i, item in enumerate(value):
            validate(item, schema["items"], f"{path}[{i}]")
    for key in ("anyOf", "oneOf"):
        if key in schema:
            errors = []
            for sub in schema[key]:
                try:
                    validate(value, sub, path)
                    break
                except AssertionError as exc:
                    errors.append(str(exc))
            else:
                raise AssertionError(f"{path}: matches none of {key}: {errors}")


# ---------------------------------------------------------------- tests of the helpers

def test_free_port_is_bindable():
    port = free_port()
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))


def test_schema_checker_catches_mistakes():
    schema = {"type": "object", "properties": {"a": {"type": "number"}}, "required": ["a"]}
    check_schema(schema)
    validate(json.loads('{"a": 1.5}'), schema)
    for bad in ({"b": 1}, {"a": "x"}, [1]):
        try:
            validate(bad, schema)
        except AssertionError:
            continue
        raise AssertionError(f"{bad} should not validate")
    try:
        check_schema({"type": "thing"})
    except AssertionError:
        pass
    else:
        raise AssertionError("bad type accepted")
