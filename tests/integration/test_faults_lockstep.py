"""A lockstep run with link faults over real processes: the same numbers as the in-process
fleet with the same faults (reproducible message for message), and the report shows them."""

import json
import subprocess

import numpy as np
import pytest

from fleetform.bus.messages import FaultRule, Faults, Sensor, State, decode
from fleetform.scenarios import scenario as scenarios
from fleetform.tools.mcapio import records, vehicle_messages
from fleetform.tools.offline import fly
from tests.conftest import FLEET, Procs, free_port

pytestmark = pytest.mark.integration


def fly_recorded(tmp_path, *args):
    """A 20 s lockstep `fleet up ... --record`; the recording's path."""
    out = tmp_path / "run.mcap"
    ps = Procs(tmp_path)
    try:
        p = ps.module("fleet", "tools.cli", "up", "--clock", "lockstep", "-q", "--duration", "20",
                     "--meeting", f"tcp/127.0.0.1:{free_port()}", "--record", str(out), *args)
        assert p.wait(300) == 0, ps.log("fleet")
    finally:
        ps.stop()
    return out


def by_tick(path, suffix, kind):
    """Recorded messages of ``kind`` on keys ending in ``suffix``, by tick and id (sensors
    and commands alone or in a host's batch)."""
    out = {}
    if suffix in ("/sensor", "/cmd"):
        msgs = vehicle_messages(records(path), suffix[1:])
    else:
        msgs = (decode(r.data, kind) for r in records(path) if r.topic.endswith(suffix))
    for m in msgs:
        out.setdefault(m.tick, {})[m.id] = m
    return out


FAULTS = ('faults = [{loss = 0.3, delay_ms = 50.0, jitter_ms = 10.0}, '
          '{link = "sensor", loss = 0.1, delay_ms = 20.0}, '
          '{link = "cmd", loss = 0.1, delay_ms = 20.0}]\nfault_seed = 4\n')


@pytest.mark.parametrize("per_process", ["1", "3"], ids=["process per agent", "one host"])
def test_every_kind_of_link_fault_from_a_scenario_matches_in_process(tmp_path, per_process):
    paper = (scenarios.HERE / "paper.toml").read_text()
    first = 'reference = { kind = "hold", x = 0.0, y = 0.0 }\n'
    sc_file = tmp_path / "faulty.toml"
    sc_file.write_text(paper.replace(first, first + FAULTS, 1).replace('name = "paper"',
                                                                      'name = "faulty"'))
    out = fly_recorded(tmp_path, "--scenario", str(sc_file), "--agents-per-process",
                       per_process)
    sensors = by_tick(out, "/sensor", Sensor)
    ref = fly(scenarios.load(str(sc_file)), duration=20.0)
    # the physics saw exactly the same inputs: every vehicle state simd published matches
    for k in (100, 1000, 1999):
        for i in range(3):
            if i in sensors.get(k, {}):
                assert np.array_equal(sensors[k][i].pos, ref.pos[k, i]), (k, i)
    n_sent = sum(len(row) for row in sensors.values())
    assert 0.8 * 6000 < n_sent < 0.95 * 6000  # about 10 % of the sensors were lost
    assert ref.formation_error[ref.at(14.99)] < 0.05  # and the line still forms (2.2 cm)


@pytest.mark.parametrize("per_process", ["1", "2"], ids=["process per agent", "hosts of 2"])
def test_lockstep_with_loss_and_delay_matches_in_process(tmp_path, per_process):
    """With hosts of 2 (agents 0 and 1 in one process, 2 in another) the faulty links run
    between agents of the same host too: the link layer still draws every loss."""
    out = fly_recorded(tmp_path, "--loss", "0.3", "--delay", "50", "--jitter", "10",
                       "--fault-seed", "4", "--agents-per-process", per_process)
    states = by_tick(out, "/state", State)
    pos = np.array([[states[k][i].pos for i in range(3)] for k in sorted(states)])
    f = Faults(seq=0, t=0.0, stamp=0, version=9, t_apply=0.0, seed=4,
               rules=[FaultRule(loss=0.3, delay_ms=50.0, jitter_ms=10.0)])
    ref = fly(scenarios.load("paper"), duration=20.0, extra=[f])
    assert pos.shape == ref.pos.shape and np.array_equal(pos, ref.pos)
    # what each agent says it lost is the same too, tick by tick (not arrival-dependent)
    for k in sorted(states):
        assert {i: dict(st.lost) for i, st in states[k].items()} == ref.lost[k], k
    lost = states[max(states)][0].lost
    assert 0 < lost[1] < 2000 * 0.4  # ~30 % of agent 1's states to agent 0 were lost

    rep = json.loads(subprocess.run([*FLEET, "report", str(out),
                                     "--json"], capture_output=True, text=True,
                                    timeout=120).stdout)
    assert rep["faults"][0]["rules"][0]["loss"] == 0.3
    link = {r["link"]: r for r in rep["links"]}["1->0"]
    assert 0.2 < link["loss_rate"] < 0.45  # loss as the controller saw it, from the states
    assert 50 <= link["age_p50_ms"] <= 80  # 50 +- 10 ms of delay + a tick + holding
