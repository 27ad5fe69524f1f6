"""Fixtures and helpers shared by the integration tests."""

import numpy as np
import pytest

from fleetform.bus.messages import State, decode
from fleetform.tools.mcapio import records
from tests.conftest import Procs, free_port


def recorded_positions(path, n=3):
    """Every recorded tick's positions of agents 0..n-1, from their states (ticks, n, 3)."""
    states = {}
    for r in records(path):
        if r.topic.endswith("/state"):
            st = decode(r.data, State)
            states.setdefault(st.tick, {})[st.id] = st
    return np.array([[states[k][i].pos for i in range(n)] for k in sorted(states)])


@pytest.fixture(scope="session")
def lockstep_recording(tmp_path_factory):
    """The paper scenario flown in lockstep by `fleet up --record`: the MCAP file."""
    tmp = tmp_path_factory.mktemp("rec")
    out = tmp / "paper.mcap"
    ps = Procs(tmp)
    try:
        p = ps.module("fleet", "tools.cli", "up", "--clock", "lockstep", "-q", "--meeting",
                     f"tcp/127.0.0.1:{free_port()}", "--record", str(out),
                     "--log-dir", str(tmp / "logs"))
        assert p.wait(300) == 0, ps.log("fleet")
        yield out
    finally:
        ps.stop()
