import math

import msgspec
import pytest

from fleetform.bus.messages import (
    CONFIG_KINDS,
    Command,
    DecodeError,
    Sensor,
    SimStatus,
    State,
    config_kind,
    decode,
    encode,
    json_schema,
)

SENSOR = Sensor(seq=3, t=0.5, stamp=1, id=2, tick=50, pos=(1.0, 2.0, 1.0), vel=(0.1, 0.0, 0.0),
                acc=(0.0, 0.0, 0.0), att=(0.01, -0.02, 0.0), rate=(0.0, 0.0, 0.0))


def test_roundtrip_is_exact():
    b = encode(SENSOR)
    assert decode(b, Sensor) == SENSOR
    assert encode(decode(b, Sensor)) == b  # floats survive JSON bit for bit


@pytest.mark.parametrize("payload,why", [
    (b"not json", "malformed"),
    (b'{"seq": 1}', "missing required field"),
    (encode(SENSOR).replace(b'"pos":[1.0,2.0,1.0]', b'"pos":[1.0,2.0]'), "Expected `array`"),
    (encode(SENSOR).replace(b'"pos":[1.0', b'"pos":[1e999'), ""),
    (encode(SENSOR).replace(b'"pos":[1.0', b'"pos":[1e7'), "<= 1000000.0"),
    (encode(SENSOR).replace(b'"pos":[1.0', b'"pos":["x"'), "Expected `float`"),
    (encode(SENSOR).replace(b'"id":2', b'"id":-4'), ">= 0"),
])
def test_bad_payloads_rejected(payload, why):
    with pytest.raises(DecodeError) as exc:
        decode(payload, Sensor)
    assert why in str(exc.value) and "\n" not in str(exc.value)


def test_nan_cannot_be_encoded_into_a_valid_message():
    bad = msgspec.structs.replace(SENSOR, pos=(math.nan, 0.0, 0.0))
    with pytest.raises(DecodeError):
        decode(encode(bad), Sensor)  # NaN encodes as null, which the decoder refuses


@pytest.mark.parametrize("kind", [Sensor, Command, State, SimStatus,
                                  *(k.type for k in CONFIG_KINDS)])
def test_schema_has_object_root_for_foxglove(kind):
    s = json_schema(kind)
    assert s["type"] == "object" and "properties" in s and "seq" in s["properties"]


def test_design_minimum_fields_present():
    need = {
        Sensor: {"seq", "t", "stamp", "id", "pos", "vel", "acc", "att", "rate"},
        Command: {"seq", "t", "stamp", "id", "sensor_seq", "u"},
        State: {"seq", "t", "stamp", "id", "pos", "vel", "acc", "att", "topology_version",
                "formation_version", "neighbours"},
        config_kind("topology").type: {"version", "name", "n", "edges", "pinned"},
        config_kind("formation").type: {"version", "name", "offsets", "altitude"},
    }
    for kind, fields in need.items():
        assert fields <= set(kind.__struct_fields__), kind
