"""A tiny JSON Schema checker (covers the keywords this project's schemas use), for tests
that must not depend on the schema library they check against."""
from __future__ import annotations

import math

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


