"""The derived Foxglove channels against Foxglove's own JSON Schemas (vendored, MIT)."""
from __future__ import annotations

import json

import jsonschema
import pytest
from mcap.reader import make_reader

from platoon_sim.recorder.formats.foxglove import SCHEMAS
from tests.helpers.runs import Run

pytestmark = pytest.mark.integration


def test_every_derived_message_validates_against_the_official_schemas(tmp_path):
    run = Run(tmp_path, "paper-platoon", "sim.duration=0.5")
    code, _, err = run.wait()
    assert code == 0, err
    validators = {name: jsonschema.Draft202012Validator(schema) for name, schema in SCHEMAS.items()}
    seen: dict[str, int] = {}
    with open(run.mcap, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        for schema, channel, message in reader.iter_messages():
            if not channel.topic.startswith("/foxglove/"):
                continue
            assert json.loads(schema.data) == SCHEMAS[schema.name], "the file carries the official schema"
            errors = list(validators[schema.name].iter_errors(json.loads(message.data)))
            assert not errors, (channel.topic, errors[0].message)
            seen[schema.name] = seen.get(schema.name, 0) + 1
    assert set(seen) == set(SCHEMAS) and min(seen.values()) >= 5, seen
