"""``fleet up`` as a user stops it: Ctrl-C in flight stops every process of the fleet and
leaves a whole recording."""

import os
import re
import signal

import pytest

from fleetform.tools.harness import wait_until
from fleetform.tools.mcapio import check, records
from tests.conftest import free_port

pytestmark = pytest.mark.integration


def fleet_processes(endpoint: str) -> list[int]:
    """PIDs of the processes whose command line names ``endpoint`` (this test's own port)."""
    out = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                if endpoint.encode() in f.read():
                    out.append(int(pid))
        except OSError:
            pass  # ended meanwhile
    return out


def test_ctrl_c_stops_the_whole_fleet_and_keeps_the_recording(procs, tmp_path):
    """Ctrl-C (SIGINT to the launcher alone: each daemon has its own process group) in a
    realtime flight: exit 130, no process of the fleet left, a whole recording of the flight
    so far, and a line saying so."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    rec = tmp_path / "cut.mcap"
    p = procs.module("fleet", "tools.cli", "up", "--duration", "600", "--meeting", ep,
                     "--record", str(rec), "--log-dir", str(tmp_path / "logs"))
    # its progress line, every 5 s on a pipe: "fleet: t=  3.7/600 s 3 agents flying"
    flying = re.compile(r"t=\s*([0-9.]+)/600 s 3 agents flying")
    wait_until(lambda: any(float(t) >= 1.0 for t in flying.findall(procs.log("fleet")))
               or p.poll() is not None, 180, "the fleet flying")
    assert p.poll() is None, procs.log("fleet")
    assert fleet_processes(ep)  # router, recorder, agents, simd
    p.send_signal(signal.SIGINT)
    assert p.wait(60) == 130, procs.log("fleet")
    log = procs.log("fleet")
    assert "every process of the fleet stopped" in log and f"{rec} holds the flight" in log
    assert fleet_processes(ep) == []
    assert check(rec) == []
    states = [r for r in records(rec) if r.topic == "fleet/0/state"]
    assert len(states) >= 100  # the second flown at least, at 100 Hz
