"""Decoding is total: for any payload, every decoder returns a valid value or raises the
project's own rejection, on every key of the contract, and so do the scenario and the
recording-metadata decoders. Hypothesis makes the payloads: nested, huge, NaN, wrong
types, truncated, bad encodings."""
from __future__ import annotations

import json

import msgspec
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from platoon_sim.protocol.wire import codec
from platoon_sim.protocol.wire.keys import CHANNELS, MAX_BYTES
from platoon_sim.protocol.wire.limits import RunLimits
from platoon_sim.protocol.scenario.spec import ScenarioError, from_dict, from_json
from platoon_sim.recorder.completeness import from_metadata, missing_text

DATA_CHANNELS = [ch for ch in CHANNELS if ch.struct is not None]
LIMITS = RunLimits.from_scenario(from_dict({}))
SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck))

json_leaf = st.one_of(st.none(), st.booleans(), st.integers(), st.floats(allow_nan=True, allow_infinity=True),
                      st.text(max_size=20), st.integers(min_value=-(1 << 80), max_value=1 << 80))
json_value = st.recursive(json_leaf, lambda kids: st.one_of(st.lists(kids, max_size=4),
                                                            st.dictionaries(st.text(max_size=8), kids, max_size=4)),
                          max_leaves=20)


def _example(kind: type) -> dict:
    """A plausible value of every field of `kind` (the fields a mutation starts from)."""
    out = {}
    for f in msgspec.structs.fields(kind):
        t = f.type
        out[f.name] = (0.0 if t is float else 0 if t is int else False if t is bool else "start"
                       if f.name == "command" else "info" if f.name == "level" else "x" if t is str
                       else {} if getattr(t, "__origin__", None) is dict else [])
    return out


def _nested(depth: int, opener: bytes, closer: bytes, inner: bytes = b"1") -> bytes:
    return opener * depth + inner + closer * depth


@st.composite
def hostile(draw, kind: type) -> bytes:
    """One hostile payload for a message of `kind`."""
    base = _example(kind)
    how = draw(st.sampled_from(["nested_field", "nested_top", "mutate", "truncate", "bytes", "huge",
                                "nonfinite", "bad_utf8"]))
    if how == "nested_field":  # msgspec recurses into an unknown field's value while skipping it
        depth = draw(st.integers(500, 20_000))
        body = _nested(depth, b'{"a":', b"}") if draw(st.booleans()) else _nested(depth, b"[", b"]")
        return json.dumps(base).encode()[:-1] + b', "zz": ' + body + b"}"
    if how == "nested_top":
        return _nested(draw(st.integers(500, 20_000)), b"[", b"]")
    if how == "mutate":
        field = draw(st.sampled_from(sorted(base) + ["unknown"]))
        base[field] = draw(json_value)
        return json.dumps(base, allow_nan=True).encode()
    if how == "truncate":
        data = json.dumps(base).encode()
        return data[:draw(st.integers(0, len(data) - 1))]
    if how == "bytes":
        return draw(st.binary(max_size=200))
    if how == "huge":
        return json.dumps(dict(base, pad="x" * (MAX_BYTES[kind] + draw(st.integers(1, 100))))).encode()
    if how == "nonfinite":
        floats = [n for n, v in base.items() if isinstance(v, float)] or ["t"]
        base[draw(st.sampled_from(floats))] = draw(st.sampled_from([float("nan"), float("inf"), -float("inf")]))
        return json.dumps(base, allow_nan=True).encode()
    return json.dumps(base).encode()[:-1] + b', "s": "\xff\xfe\xc0"}'


def _only_rejected(data: bytes, kind: type) -> None:
    try:
        msg = codec.decode(data, kind)
    except codec.Rejected:
        return
    assert isinstance(msg, kind)
    why = LIMITS.check(msg)  # the meaning checks cope with whatever decoded
    assert why is None or isinstance(why, str)


@pytest.mark.parametrize("channel", DATA_CHANNELS, ids=lambda ch: ch.pattern)
def test_every_decoder_of_every_key_only_rejects(channel):
    @SETTINGS
    @given(hostile(channel.struct))
    def check(data):
        _only_rejected(data, channel.struct)

    check()


@pytest.mark.parametrize("channel", DATA_CHANNELS, ids=lambda ch: ch.pattern)
def test_the_plain_example_decodes_and_the_deep_one_is_rejected(channel):
    """The generator's base is a valid message (so the mutations test something), and a 10 kB
    deeply nested field, which used to escape as RecursionError, is a rejection."""
    kind = channel.struct
    assert isinstance(codec.decode(json.dumps(_example(kind)).encode(), kind), kind)
    deep = json.dumps(_example(kind)).encode()[:-1] + b', "zz": ' + _nested(5000, b"[", b"]") + b"}"
    with pytest.raises(codec.Rejected, match="nested too deeply|over the channel.s limit"):
        codec.decode(deep, kind)


@SETTINGS
@given(st.one_of(st.binary(max_size=300), json_value.map(lambda v: json.dumps(v, allow_nan=True).encode()),
                 st.integers(500, 20_000).map(lambda d: _nested(d, b'{"sim":', b"}", b"{}"))))
def test_a_resolved_scenario_decodes_or_is_a_scenario_error(data):
    try:
        from_json(data)
    except ScenarioError:
        pass


@SETTINGS
@given(st.dictionaries(st.text(max_size=20), st.one_of(st.text(max_size=40), json_value.map(json.dumps),
                                                       st.integers(500, 5000).map(lambda d: "[" * d + "]" * d)),
                       max_size=6))
def test_garbage_completeness_metadata_decodes_to_something_usable(md):
    report = from_metadata({"completeness": md})
    assert report is None or isinstance(report["complete"], bool)
    if report is not None:
        missing_text(report)  # what `info` and `run` print from it
