"""docs/wire.md is the users' wire contract: it names every key kind and every field of every
message Struct, so a field added in code and not documented fails here."""

import re
from pathlib import Path

import pytest

from fleetform.bus import messages as m

DOC = (Path(__file__).resolve().parents[2] / "docs" / "wire.md").read_text()
STRUCTS = [m.Sensor, m.Command, m.SensorBatch, m.CommandBatch, m.State, m.NeighbourUse,
           m.Topology, m.Formation, m.Reference, m.Faults, m.FaultRule, m.SimStatus,
           m.ConfigHeld, m.VehicleSnapshot, m.Liveliness, m.FleetMetrics, m.LinkMetrics]


@pytest.mark.parametrize("kind", STRUCTS, ids=lambda k: k.__name__)
def test_every_field_is_documented(kind):
    missing = [f for f in kind.__struct_fields__ if not re.search(rf"`{f}(\[\d\])?`", DOC)
               and f not in ("seq", "t", "stamp")]
    assert not missing, f"{kind.__name__}: {missing} not in docs/wire.md"
    assert kind.__name__ in DOC


def test_every_mode_and_config_key_is_documented():
    for mode in m.MODES:
        assert f"`{mode}`" in DOC
    for k in m.CONFIG_KINDS:
        assert f"`{k.key}`" in DOC
