"""Tools that meet without a fleet: a replay holds the meeting point itself when nobody
does, and waits for a subscriber rather than publish to nobody; a dashboard and a recorder
started beside it see the recorded fleet."""

import re
import time

import pytest

from fleetform.bus.messages import State, decode
from fleetform.tools.mcapio import records
from tests.conftest import free_port

pytestmark = pytest.mark.integration


def test_replay_alone_then_dash_and_record_meet_it(procs, tmp_path, lockstep_recording):
    ep = f"tcp/127.0.0.1:{free_port()}"  # nobody holds it: no router, no fleet
    rerec = tmp_path / "again.mcap"
    # a lockstep recording spans a few wall seconds: replayed at half speed, about ten
    replay = procs.module("replay", "tools.cli", "replay", str(lockstep_recording), "--rate",
                          "0.5", "-q", "-e", ep)
    deadline = time.monotonic() + 20
    while "waiting for a subscriber" not in procs.log("replay") and time.monotonic() < deadline:
        time.sleep(0.1)
    assert "holding the meeting point" in procs.log("replay")  # and says so
    assert replay.poll() is None  # nothing was published to nobody
    procs.module("recorder", "tools.cli", "record", "-o", str(rerec), "-q", "-e", ep)
    deadline = time.monotonic() + 30
    while "replay: " not in procs.log("replay").split("waiting")[-1] and \
            time.monotonic() < deadline:
        time.sleep(0.05)  # the recorder met it, so the replay began
    # the dashboard watches the whole replay (however long the recording's quiet start:
    # a fixed window of a few seconds once fell in it, in CI), then is stopped
    dash = procs.module("dash", "tools.cli", "dash", "--plain", "--plain-every", "1",
                        "--duration", "300", "-e", ep)
    assert replay.wait(120) == 0, procs.log("replay")
    time.sleep(1.5)  # a frame or more after the last state
    assert dash.poll() is None, procs.log("dash")
    procs.stop(["dash"], timeout=10)
    frames = procs.log("dash")
    assert re.search(r"^0\s+(flying|holding)", frames, re.M), frames[-2000:]
    assert "Traceback" not in frames, frames[-2000:]
    procs.stop(["recorder"], timeout=30)
    replayed = [r.data for r in records(lockstep_recording) if r.topic.endswith("/state")]
    got = [r.data for r in records(rerec) if r.topic.endswith("/state")]
    # the replay began when the recorder subscribed: it re-recorded every replayed state,
    # byte for byte
    assert sorted(got) == sorted(replayed) and len(got) == 13500
    assert decode(got[0], State).tick == 0

