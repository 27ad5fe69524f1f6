"""The paper scenario flown by real processes (router, simd, 3 agents) in lockstep."""

import signal
import time

import numpy as np
import pytest

from fleetform.bus.messages import Formation
from fleetform.scenarios import scenario as scenarios
from fleetform.scenarios.scenario import timeline
from fleetform.tools.analysis import formation_errors
from fleetform.tools.offline import fly
from fleetform.topology.named import named_topology
from tests.conftest import free_port
from tests.integration.test_crashes import hline_error, publish_scenario, start_fleet

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    from tests.conftest import Procs, Watcher
    tmp = tmp_path_factory.mktemp("lockstep")
    ep = f"tcp/127.0.0.1:{free_port()}"
    ps = Procs(tmp)
    ps.module("router", "tools.cli", "router", "-l", ep)
    w = Watcher(ep)
    try:
        w.wait_connected()
        p = ps.module("fleet", "tools.cli", "up", "--clock", "lockstep", "--meeting", ep, "-q",
                     "--no-router", "--log-dir", str(tmp / "logs"))
        rc = p.wait(300)
        assert rc == 0, ps.log("fleet")
        with w.lock:
            states = dict(w.states)
        yield states, ps.log("fleet")
    finally:
        w.close()
        ps.stop()


def series(states, n=3):
    ticks = sorted(k for k, row in states.items() if len(row) == n)
    t = np.array([states[k][0].t for k in ticks])
    pos = np.array([[states[k][i].pos for i in range(n)] for k in ticks])
    return ticks, t, pos


def test_every_tick_of_every_agent_arrived(paper_run):
    states, _ = paper_run
    ticks, _, _ = series(states)
    assert ticks == list(range(4500))  # 45 s at 100 Hz


def test_formation_bounds(paper_run):
    states, _ = paper_run
    _, t, pos = series(states)
    sc = scenarios.load("paper")
    forms = [m for m in timeline(sc, 3) if isinstance(m, Formation)]
    err = formation_errors(t, pos, [0, 1, 2], forms)
    at = lambda s: int(np.searchsorted(t, s - 1e-9))  # noqa: E731
    assert err[at(14.99)] < 0.01 and err[at(24.99)] < 0.01  # end of each hold: < 1 cm
    assert np.nanmax(err[at(30.0):]) < 0.03  # circle: < 3 cm


def test_same_numbers_as_the_in_process_fleet(paper_run):
    states, _ = paper_run
    ticks, _, pos = series(states)
    ref = fly(scenarios.load("paper"))
    k = min(len(ticks), len(ref.t))
    assert np.array_equal(pos[:k], ref.pos[:k])  # bit for bit: lockstep is deterministic


def test_topology_switch_misses_no_tick(paper_run):
    states, _ = paper_run
    l1, l2 = named_topology("L1", 3), named_topology("L2", 3)
    for k in range(1, 4500):
        graph = l2 if 1500 <= k < 2500 else l1
        for i in range(3):
            used = states[k][i].neighbours
            assert set(used) == set(graph.in_neighbours(i)), (k, i, used)
            assert all(abs(u.age - 0.01) < 1e-9 for u in used.values())  # one tick old


def test_stalled_agent_gets_its_vehicle_back_at_the_current_tick(procs, watcher_factory,
                                                                  tmp_path):
    """An agent stopped (SIGSTOP) past --lockstep-timeout: simd runs on without it (its
    vehicle gets no sensor and goes to failsafe), and once it resumes it flies from the
    current tick, not through a queue of old sensors it could never catch up with."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    sc = start_fleet(procs, tmp_path, ep, "--clock", "lockstep", "--lockstep-timeout", "0.5")
    w = watcher_factory(ep)
    w.wait_connected()
    publish_scenario(ep, sc)
    w.wait_for(lambda: hline_error(w) < 0.01, 120, "the line formed")
    try:
        procs.kill("agent1", signal.SIGSTOP)
        tick0 = w.status.tick
        w.wait_for(lambda: w.status.tick > tick0 + 300, 60, "simd running on without agent 1")
    finally:
        procs.kill("agent1", signal.SIGCONT)

    def lag():
        with w.lock:
            ticks = {i: s.tick for i, s in w.latest.items()}
        return max(ticks.values()) - ticks.get(1, -10**9)
    w.wait_for(lambda: lag() <= 5, 30, "agent 1 answering the current tick")
    w.wait_for(lambda: hline_error(w) < 0.01, 120, "the line formed again")
    assert "agent 1 answers again" in procs.log("simd")
    # nobody answering pauses the clock (it does not fly physics for nobody)
    try:
        for i in range(3):
            procs.kill(f"agent{i}", signal.SIGSTOP)
        time.sleep(1.0)
        tick0 = w.status.tick
        time.sleep(3.0)
        assert w.status.tick - tick0 < 20
    finally:
        for i in range(3):
            procs.kill(f"agent{i}", signal.SIGCONT)
    w.wait_for(lambda: lag() <= 5 and w.status.tick > tick0 + 100, 60, "the clock running")
    w.wait_for(lambda: hline_error(w) < 0.01, 120, "the line held")
    # a stalled agent killed and restarted is fed sensors again from its first tick
    procs.kill("agent1", signal.SIGSTOP)
    tick0 = w.status.tick
    w.wait_for(lambda: w.status.tick > tick0 + 300, 60, "simd running on without agent 1")
    procs.kill("agent1")
    procs.module("agent1", "agentd.daemon", "--id", "1", "-e", ep)
    w.wait_for(lambda: lag() <= 5, 60, "the restarted agent 1 flying at the current tick")
    w.wait_for(lambda: hline_error(w) < 0.01, 120, "the line formed with the new agent 1")


def test_a_flight_shorter_than_a_tick_ends_with_a_word_not_a_crash(procs, tmp_path):
    """No tick flown, no state heard: fleet up says so and exits 0 (it crashed on the
    summary's empty arrays)."""
    p = procs.module("fleet", "tools.cli", "up", "--clock", "lockstep", "--duration", "0.001",
                     "--meeting", f"tcp/127.0.0.1:{free_port()}", "-q", "--log-dir",
                     str(tmp_path / "logs"))
    assert p.wait(120) == 0, procs.log("fleet")
    assert "no agent state heard: nothing to summarise" in procs.log("fleet")
    # the paper's switches at 15 and 25 s are told never to apply in so short a flight
    assert "come after the flight ends at t=0.001 s and never apply" in procs.log("fleet")
