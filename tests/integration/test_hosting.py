"""Many agents per process (agentd --id 0-2): each agent stays its own node on the bus; a
host that dies takes only its own agents with it; fleet up scales to a hundred."""

import signal
import subprocess

import numpy as np
import pytest

from fleetform.scenarios import scenario as scenarios
from fleetform.tools.harness import module_argv
from fleetform.tools.offline import fly
from fleetform.topology.formations import formation_error, formation_offsets
from tests.conftest import free_port
from tests.integration.conftest import recorded_positions

pytestmark = pytest.mark.integration

HOLD6 = """name = "hold6"
duration = 600.0
[fleet]
n = 6
seed = 3
area = 3.0
[[events]]
t = 0.0
topology = "biring"
pinned = "leader"
formation = "line"
altitude = 1.0
reference = { kind = "hold", x = 0.0, y = 0.0 }
"""


def line_error(w, ids, n=6):
    """The formation error of ``ids`` alone (their part of the line)."""
    with w.lock:
        latest = {i: w.latest.get(i) for i in ids}
    if any(s is None for s in latest.values()):
        return float("inf")
    offs = formation_offsets("line", n)
    pos = np.array([latest[i].pos for i in ids])
    return formation_error(pos, np.array([offs[i] for i in ids]))


def test_each_hosted_agent_is_its_own_node(procs, watcher_factory, tmp_path):
    """Two hosts of three; SIGKILL of one: its agents' neighbours drop them by liveliness,
    the other host's agents keep their formation; restarted, they come back."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    sc = tmp_path / "hold6.toml"
    sc.write_text(HOLD6)
    procs.module("router", "tools.cli", "router", "-l", ep)
    procs.module("hostA", "agentd.daemon", "--id", "0-2", "-e", ep)
    procs.module("hostB", "agentd.daemon", "--id", "3-5", "-e", ep)
    procs.module("simd", "simd.daemon", "--scenario", str(sc), "-e", ep)
    w = watcher_factory(ep)
    w.wait_connected()
    w.wait_agents(range(6))
    r = subprocess.run(module_argv("tools.cli", "scenario", str(sc), "--no-wait", "-e", ep),
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "applied by 6/6 agents" in r.stdout
    w.wait_for(lambda: line_error(w, range(6)) < 0.01, 90, "the line of six formed")
    with w.lock:
        used = {i: set(w.latest[i].neighbours) for i in range(6)}
    assert used == {0: {1, 5}, 1: {0, 2}, 2: {1, 3}, 3: {2, 4}, 4: {3, 5}, 5: {0, 4}}

    procs.kill("hostB", signal.SIGKILL)

    def dropped():
        with w.lock:
            return 3 not in w.latest[2].neighbours and 5 not in w.latest[0].neighbours
    w.wait_for(dropped, 10, "agents 0 and 2 dropping the dead host's agents")
    w.wait_for(lambda: w.status is not None and {3, 4, 5} <= set(w.status.landed), 30,
               "the dead host's vehicles landed by their failsafe")
    assert line_error(w, range(3)) < 0.01  # the others keep their part of the formation
    assert all(p.poll() is None for n, p in procs.procs.items() if n != "hostB")

    procs.module("hostB2", "agentd.daemon", "--id", "3-5", "-e", ep)
    w.wait_for(lambda: w.status is not None and not {3, 4, 5} & set(w.status.landed), 30,
               "the restarted host flying its vehicles")
    w.wait_for(lambda: line_error(w, range(6)) < 0.01, 90, "the line of six formed again")
    assert "late join: got topology" in procs.log("hostB2")


def test_one_process_per_agent_gives_the_same_numbers(procs, tmp_path):
    """The paper in lockstep with one agentd per agent: bit for bit the in-process fleet (the
    default, one host of three, is checked in test_lockstep.py)."""
    out = tmp_path / "k1.mcap"
    p = procs.module("fleet", "tools.cli", "up", "--clock", "lockstep", "-q", "--duration",
                     "15", "--agents-per-process", "1", "--meeting",
                     f"tcp/127.0.0.1:{free_port()}", "--record", str(out))
    assert p.wait(300) == 0, procs.log("fleet")
    ref = fly(scenarios.load("paper"), duration=15.0)
    assert np.array_equal(recorded_positions(out), ref.pos)


def test_fleet_up_a_hundred_agents(procs, tmp_path):
    """fleet up -n 100 on the ring scenario, lockstep, a short flight: every agent hosted,
    answered every tick, and the run ends by itself with its summary."""
    p = subprocess.run(module_argv("tools.cli", "up", "-n", "100", "--scenario", "ring",
                                   "--clock", "lockstep", "--duration", "2", "-q",
                                   "--meeting", f"tcp/127.0.0.1:{free_port()}",
                                   "--log-dir", str(tmp_path / "logs"), "--start-timeout",
                                   "120"),
                       capture_output=True, text=True, timeout=400, start_new_session=True)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "scenario ring: 100 agents" in p.stdout and "line" in p.stdout
    hosts = sorted(f.name for f in (tmp_path / "logs").glob("agent*.log"))
    assert len(hosts) >= 2 and all(h.startswith("agents") for h in hosts), hosts  # hosted
    log = (tmp_path / "logs" / "simd.log").read_text()
    assert "stopped at t=2.00 s (tick 200)" in log and "no command from" not in log
