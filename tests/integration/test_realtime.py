"""Realtime fleets of real processes: started in any order, driven by the fleet CLI."""

import subprocess
import time

import numpy as np
import pytest

from fleetform.topology.formations import formation_error, formation_offsets
from tests.conftest import FLEET, free_port

pytestmark = [pytest.mark.integration, pytest.mark.realtime]


def fleet_cli(ep, *args, timeout=30):
    return subprocess.run([*FLEET, *args, "-e", ep],
                          capture_output=True, text=True, timeout=timeout,
                          start_new_session=True)


def current_error(w, name, n=3):
    with w.lock:
        latest = dict(w.latest)
    pos = np.array([latest[i].pos for i in range(n)])
    return formation_error(pos, np.array(list(formation_offsets(name, n).values())))


def test_any_start_order_then_cli_changes(procs, watcher_factory):
    ep = f"tcp/127.0.0.1:{free_port()}"
    # agents first, then simd, the meeting point last: nobody may care
    for i in range(3):
        procs.module(f"agent{i}", "agentd.daemon", "--id", str(i), "-e", ep)
    procs.module("simd", "simd.daemon", "-n", "3", "--seed", "7", "-e", ep)
    time.sleep(1.0)
    procs.module("router", "tools.cli", "router", "-l", ep)
    w = watcher_factory(ep)
    w.wait_connected()
    # agents started before the router: in a slow hour none may be live at once
    r = fleet_cli(ep, "scenario", "paper", "--no-wait", "--timeout", "40", timeout=60)
    assert r.returncode == 0, r.stderr
    w.wait_for(lambda: len(w.latest) == 3 and all(s.mode == "flying" for s in w.latest.values()),
               20, "three flying agents")
    # realtime: converge to the horizontal line (bound generous: the machine may be loaded)
    w.wait_for(lambda: current_error(w, "hline") < 0.01, 30, "hline formation error < 1 cm")
    v0 = max(s.formation_version for s in w.latest.values())

    r = fleet_cli(ep, "formation", "vline")
    assert r.returncode == 0, r.stderr
    r = fleet_cli(ep, "topology", "L2")
    assert r.returncode == 0, r.stderr
    w.wait_for(lambda: all(s.formation_version > v0 for s in w.latest.values()), 10,
               "the new formation in every agent")
    w.wait_for(lambda: current_error(w, "vline") < 0.01, 30, "vline formation error < 1 cm")
    with w.lock:
        used = {i: set(w.latest[i].neighbours) for i in range(3)}
    assert used == {0: {2}, 1: {0}, 2: {1}}  # L2: i listens to i-1
    for name, p in procs.procs.items():
        assert p.poll() is None, f"{name} died:\n{procs.log(name)}"


def test_fleet_up_realtime_converges(procs, watcher_factory):
    ep = f"tcp/127.0.0.1:{free_port()}"
    procs.module("router", "tools.cli", "router", "-l", ep)
    w = watcher_factory(ep)
    w.wait_connected()
    p = procs.module("fleet", "tools.cli", "up", "--meeting", ep, "--no-router", "-q",
                    "--duration", "10")
    assert p.wait(60) == 0, procs.log("fleet")
    with w.lock:
        ticks = sorted(k for k, row in w.states.items() if len(row) == 3)
        rows = [w.states[k] for k in ticks]
    hline = np.array(list(formation_offsets("hline", 3).values()))
    err = [formation_error(np.array([r[i].pos for i in range(3)]), hline) for r in rows]
    assert err[0] > 0.5 and min(err[-100:]) < 0.01  # from spread out to a line
    assert len(ticks) > 800  # most of the 1000 ticks were seen by a passive listener


def test_late_joiner_fetches_configuration_by_itself(procs, watcher_factory):
    ep = f"tcp/127.0.0.1:{free_port()}"
    procs.module("router", "tools.cli", "router", "-l", ep)
    w = watcher_factory(ep)
    w.wait_connected()
    procs.module("simd", "simd.daemon", "-n", "3", "--seed", "7", "-e", ep)
    for i in range(2):
        procs.module(f"agent{i}", "agentd.daemon", "--id", str(i), "-e", ep)
    w.wait_agents([0, 1], timeout=20)
    r = fleet_cli(ep, "scenario", "paper", "--no-wait")
    assert r.returncode == 0, r.stderr
    assert "applied by 2/2 agents" in r.stdout  # the live ones; the absent one is named
    assert "1 of the fleet's 3 agents were not live (2)" in r.stderr, r.stderr
    w.wait_for(lambda: all(s.topology_version > 0 for s in w.latest.values()), 10,
               "agents 0 and 1 configured")
    time.sleep(1.0)  # nobody publishes the configuration again after this
    procs.module("agent2", "agentd.daemon", "--id", "2", "-e", ep)
    w.wait_for(lambda: 2 in w.latest and w.latest[2].topology_version > 0, 20,
               "agent 2 to obtain the topology by itself")
    assert "late join: got topology" in procs.log("agent2")
    w.wait_for(lambda: current_error(w, "hline") < 0.01, 40, "the full hline formation")
