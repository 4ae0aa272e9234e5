"""The test helpers themselves do what the tests rely on."""
from __future__ import annotations

import json
import socket

from tests.helpers.processes import free_port
from tests.helpers.schemas import check_schema, validate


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
