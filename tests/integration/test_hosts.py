"""A fleet across (simulated) hosts: host k on loopback address 127.0.0.(k+2), a router on
each linked to the first, every daemon a client of its own host's router. Nothing here
listens on or sends to anything but loopback."""

import subprocess

import numpy as np
import pytest

from fleetform.scenarios import scenario as scenarios
from fleetform.tools.harness import module_argv
from fleetform.tools.offline import fly
from tests.conftest import free_port
from tests.integration.conftest import recorded_positions
from tests.integration.test_hosting import HOLD6, line_error

pytestmark = pytest.mark.integration


@pytest.mark.parametrize("secure", [False, True], ids=["plain", "secured"])
def test_three_hosts_fly_the_paper_bit_for_bit(tmp_path, secure):
    out = tmp_path / "hosts.mcap"
    extra = []
    if secure:
        prof = tmp_path / "profile"
        r = subprocess.run(module_argv("tools.cli", "secure", "init", str(prof), "-n", "3"),
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr
        extra = ["--secure", str(prof)]  # the routers authenticate each other too
    r = subprocess.run(module_argv("tools.cli", "up", "--clock", "lockstep", "-q", "--hosts", "3",
                                   "--duration", "15", "--meeting",
                                   f"tcp/127.0.0.1:{free_port()}", "--record", str(out),
                                   "--log-dir", str(tmp_path / "logs"), *extra),
                       capture_output=True, text=True, timeout=300, start_new_session=True)
    assert r.returncode == 0, r.stdout + r.stderr
    logs = tmp_path / "logs"
    for k in range(3):
        assert f"127.0.0.{k + 2}:" in (logs / f"router{k}.log").read_text()
    pos = recorded_positions(out)
    ref = fly(scenarios.load("paper"), duration=15.0)
    assert np.array_equal(pos, ref.pos)


def test_three_hosts_realtime(tmp_path):
    r = subprocess.run(module_argv("tools.cli", "up", "-q", "--hosts", "3", "--duration", "10",
                                   "--meeting", f"tcp/127.0.0.1:{free_port()}"),
                       capture_output=True, text=True, timeout=120, start_new_session=True)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "hline / L1" in r.stdout


def test_a_host_router_killed_cuts_only_its_agents(procs, watcher_factory, tmp_path):
    """Six agents on three hosts (two each, simd on the first), realtime: SIGKILL of host 2's
    router cuts agents 4 and 5 (their neighbours drop them; the others keep their part of
    the line); a router restarted there brings them back."""
    port = free_port()
    ep = [f"tcp/127.0.0.{k + 2}:{port}" for k in range(3)]
    sc = tmp_path / "hold6.toml"
    sc.write_text(HOLD6)
    procs.module("router0", "tools.cli", "router", "-l", ep[0])
    for k in (1, 2):
        procs.module(f"router{k}", "tools.cli", "router", "-l", ep[k], "-e", ep[0])
    client = ["-m", "client"]
    procs.module("simd", "simd.daemon", "--scenario", str(sc), *client, "-e", ep[0])
    for k in range(3):
        procs.module(f"host{k}", "agentd.daemon", "--id", f"{2 * k}-{2 * k + 1}", *client,
                     "-e", ep[k])
    w = watcher_factory(ep[1])  # a watcher on the middle host
    w.wait_connected()
    w.wait_agents(range(6))
    r = subprocess.run(module_argv("tools.cli", "scenario", str(sc), "--no-wait", "-m",
                                   "client", "-e", ep[0]),
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "applied by 6/6" in r.stdout, r.stdout + r.stderr
    w.wait_for(lambda: line_error(w, range(6)) < 0.01, 90, "the line of six")

    procs.kill("router2")

    def cut():
        with w.lock:
            return 4 not in w.latest[3].neighbours and 5 not in w.latest[0].neighbours
    w.wait_for(cut, 15, "agents 3 and 0 dropping the cut-off agents 4 and 5")
    w.wait_for(lambda: {4, 5} <= set(w.status.failsafe), 15, "their vehicles in failsafe")
    assert line_error(w, range(4)) < 0.01  # the rest keep their part of the formation
    assert procs.procs["host2"].poll() is None  # cut off, not dead: it waits for its router

    procs.module("router2b", "tools.cli", "router", "-l", ep[2], "-e", ep[0])
    w.wait_for(lambda: not {4, 5} & set(w.status.failsafe), 30, "agents 4 and 5 back")
    w.wait_for(lambda: line_error(w, range(6)) < 0.01, 90, "the line of six again")
