"""Property-based fuzzing of every wire decoder: whatever the bytes, ``decode`` either
returns a message whose every number is finite and bounded, or raises DecodeError."""

import json
import math

import msgspec
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fleetform.bus.messages import (
    CONFIG_KINDS,
    Command,
    DecodeError,
    Sensor,
    SimStatus,
    State,
    decode,
    encode,
)

TYPES = [Sensor, Command, State, SimStatus, *(k.type for k in CONFIG_KINDS)]

VALID = {
    Sensor: Sensor(seq=1, t=0.5, stamp=1, id=2, tick=50, pos=(1.0, 2.0, 1.0),
                   vel=(0.0, 0.0, 0.0), acc=(0.0, 0.0, 0.0), att=(0.0, 0.0, 0.0),
                   rate=(0.0, 0.0, 0.0)),
    Command: Command(seq=1, t=0.5, stamp=1, id=2, sensor_seq=1, tick=50, u=(4.9, 0, 0, 0)),
    State: State(seq=1, t=0.5, stamp=1, id=2, tick=50, pos=(1.0, 2.0, 1.0), vel=(0.0, 0.0, 0.0),
                 acc=(0.0, 0.0, 0.0), att=(0.0, 0.0, 0.0), topology_version=1,
                 formation_version=2),
}

json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-2**70, 2**70)
    | st.floats(allow_nan=False, allow_infinity=False) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=6), inner,
                                                                max_size=5),
    max_leaves=10)


def numbers(obj):
    if isinstance(obj, msgspec.Struct):
        for f in obj.__struct_fields__:
            yield from numbers(getattr(obj, f))
    elif isinstance(obj, dict):
        for k, v in obj.items():
            yield from numbers(k)
            yield from numbers(v)
    elif isinstance(obj, list | tuple):
        for v in obj:
            yield from numbers(v)
    elif isinstance(obj, float):
        yield obj


def check(payload: bytes, kind) -> None:
    try:
        msg = decode(payload, kind)
    except DecodeError:
        return
    assert isinstance(msg, kind)
    for x in numbers(msg):
        assert math.isfinite(x) and abs(x) <= 1e6


FUZZ = settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
FUZZ_BYTES = settings(max_examples=3000, deadline=None)


@pytest.mark.parametrize("kind", TYPES, ids=lambda k: k.__name__)
@FUZZ_BYTES
@given(data=st.binary(max_size=200))
def test_arbitrary_bytes(kind, data):
    check(data, kind)


@pytest.mark.parametrize("kind", TYPES, ids=lambda k: k.__name__)
@FUZZ
@given(value=json_values)
def test_arbitrary_json(kind, value):
    check(json.dumps(value).encode(), kind)


@pytest.mark.parametrize("kind", list(VALID), ids=lambda k: k.__name__)
@FUZZ
@given(data=st.data())
def test_mutated_valid_messages(kind, data):
    d = json.loads(encode(VALID[kind]))
    field = data.draw(st.sampled_from(sorted(d)))
    d[field] = data.draw(json_values | st.sampled_from(["NaN", 1e308, -1e308, [1.0] * 7]))
    text = json.dumps(d).replace('"NaN"', "NaN")
    check(text.encode(), kind)
    if data.draw(st.booleans()):  # and an overflowing literal, which JSON parses as inf
        check(text.replace("1e+308", "1e999").encode(), kind)
