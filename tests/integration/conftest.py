"""Fixtures shared by the integration tests."""

import pytest

from tests.conftest import Procs, free_port


@pytest.fixture(scope="session")
def lockstep_recording(tmp_path_factory):
    """The paper scenario flown in lockstep by `fleet up --record`: the MCAP file."""
    tmp = tmp_path_factory.mktemp("rec")
    out = tmp / "paper.mcap"
    ps = Procs(tmp)
    try:
        p = ps.module("fleet", "tools.cli", "up", "--clock", "lockstep", "-q", "--meeting",
                     f"tcp/127.0.0.1:{free_port()}", "--record", str(out))
        assert p.wait(300) == 0, ps.log("fleet")
        yield out
    finally:
        ps.stop()
