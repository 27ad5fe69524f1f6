"""A lockstep run with link faults over real processes: the same numbers as the in-process
fleet with the same faults (reproducible message for message), and the report shows them."""

import json
import subprocess
import sys

import numpy as np
import pytest

import scenarios
from bus.messages import FaultRule, Faults, State, decode
from tests.conftest import Procs, free_port
from tools.mcapio import records
from tools.offline import fly

pytestmark = pytest.mark.integration


def test_lockstep_with_loss_and_delay_matches_in_process(tmp_path):
    out = tmp_path / "faulty.mcap"
    ps = Procs(tmp_path)
    try:
        p = ps.start("fleet", "tools.cli", "up", "--clock", "lockstep", "-q", "--duration", "20",
                     "--loss", "0.3", "--delay", "50", "--jitter", "10", "--fault-seed", "4",
                     "--meeting", f"tcp/127.0.0.1:{free_port()}", "--record", str(out))
        assert p.wait(300) == 0, ps.log("fleet")
    finally:
        ps.stop_all()
    states = {}
    for r in records(out):
        if r.topic.endswith("/state"):
            s = decode(r.data, State)
            states.setdefault(s.tick, {})[s.id] = s
    pos = np.array([[states[k][i].pos for i in range(3)] for k in sorted(states)])
    f = Faults(seq=0, t=0.0, stamp=0, version=9, t_apply=0.0, seed=4,
               rules=[FaultRule(loss=0.3, delay_ms=50.0, jitter_ms=10.0)])
    ref = fly(scenarios.load("paper"), duration=20.0, extra=[f])
    assert pos.shape == ref.pos.shape and np.array_equal(pos, ref.pos)
    lost = states[max(states)][0].lost
    assert 0 < lost[1] < 2000 * 0.4  # ~30 % of agent 1's states to agent 0 were lost

    rep = json.loads(subprocess.run([sys.executable, "-m", "tools.cli", "report", str(out),
                                     "--json"], capture_output=True, text=True,
                                    timeout=120).stdout)
    assert rep["faults"][0]["rules"][0]["loss"] == 0.3
    link = {r["link"]: r for r in rep["links"]}["1->0"]
    assert 0.2 < link["loss_rate"] < 0.45  # loss as the controller saw it, from the states
    assert 50 <= link["age_p50_ms"] <= 80  # 50 +- 10 ms of delay + a tick + holding
