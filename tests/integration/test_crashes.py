"""Processes killed in flight (realtime, real processes): what the fleet does, read from
its own messages. Bounds are generous: the machine may be loaded."""

import signal
import subprocess
import time

import numpy as np
import pytest

from fleetform.tools import harness
from fleetform.topology.formations import formation_error, formation_offsets
from tests.conftest import FLEET, free_port

pytestmark = [pytest.mark.integration, pytest.mark.realtime]

HOLD = """name = "hold"
duration = 600.0
[fleet]
n = 3
seed = 7
[[events]]
t = 0.0
topology = "biring"
pinned = "leader"
formation = "hline"
altitude = 1.0
reference = { kind = "hold", x = 0.0, y = 0.0 }
"""


def start_fleet(procs, tmp_path, ep, *simd_args):
    """Router, three agents and simd holding a line (a 600 s scenario): its file."""
    sc = tmp_path / "hold.toml"
    sc.write_text(HOLD)
    harness.start_fleet(procs, ep, 3, simd_args=("--scenario", str(sc), *simd_args))
    return sc


def hline_error(w, altitude=1.0):
    """The horizontal line's error in the plane, or how far a vehicle is off the held
    altitude if that is more (a landed vehicle in its slot is not in formation)."""
    with w.lock:
        latest = dict(w.latest)
    if len(latest) < 3:
        return float("inf")
    pos = np.array([latest[i].pos for i in range(3)])
    plane = formation_error(pos, np.array(list(formation_offsets("hline", 3).values())))
    return max(plane, float(np.max(np.abs(pos[:, 2] - altitude))))


def exit_status(proc, timeout):
    """``proc``'s exit status, or None if it still runs after ``timeout`` s (the caller's
    assertion then shows its log, which a TimeoutExpired would not)."""
    try:
        return proc.wait(timeout)
    except subprocess.TimeoutExpired:
        return None


def publish_scenario(ep, sc):
    r = subprocess.run([*FLEET, "scenario", str(sc), "--no-wait", "--timeout", "40",
                        "-e", ep], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr


def flying_line(procs, watcher_factory, tmp_path):
    """A realtime fleet of 3 holding the line, and a watcher on it: (endpoint, scenario,
    watcher)."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    sc = start_fleet(procs, tmp_path, ep)
    w = watcher_factory(ep)
    w.wait_connected()
    publish_scenario(ep, sc)
    w.wait_for(lambda: hline_error(w) < 0.01, 40, "the line formed")
    return ep, sc, w


def test_agent_killed_and_restarted(procs, watcher_factory, tmp_path):
    ep, sc, w = flying_line(procs, watcher_factory, tmp_path)
    kill_ns = time.time_ns()
    procs.kill("agent2")
    # neighbours notice (liveliness) within 100 ms: their states stop using agent 2
    def noticed():
        with w.lock:
            return [s for s in (w.latest.get(0), w.latest.get(1)) if s is not None
                    and s.stamp > kill_ns and 2 not in s.neighbours]
    w.wait_for(lambda: len(noticed()) == 2, 10, "agents 0 and 1 dropping agent 2")
    first = {}
    with w.lock:
        for tick in sorted(w.states):
            for i in (0, 1):
                s = w.states[tick].get(i)
                if s is not None and s.stamp > kill_ns and 2 not in s.neighbours:
                    first.setdefault(i, s.stamp)
    delays = {i: (first[i] - kill_ns) / 1e9 for i in (0, 1)}
    assert all(d < 0.1 for d in delays.values()), delays
    # the orphan is landed by simd's failsafe; the others stay where they were
    w.wait_for(lambda: w.status is not None and 2 in w.status.landed, 15, "vehicle 2 landed")
    with w.lock:
        p0, p1 = np.array(w.latest[0].pos), np.array(w.latest[1].pos)
    assert np.linalg.norm(p0[:2] - (0.0, 0.0)) < 0.05 and np.linalg.norm(p1[:2] - (1, 0)) < 0.05
    # restarted, it takes its vehicle back and rejoins the formation
    t_restart = time.monotonic()
    procs.module("agent2b", "agentd.daemon", "--id", "2", "-e", ep)
    w.wait_for(lambda: w.status is not None and 2 not in w.status.failsafe
               and 2 not in w.status.landed, 20, "vehicle 2 flying again")
    w.wait_for(lambda: hline_error(w) < 0.01, 40, "the line formed again")
    reconverged = time.monotonic() - t_restart
    assert reconverged < 40
    assert "late join: got topology" in procs.log("agent2b")
    # a second agent 2 (another terminal, the same command) is refused: two agents of one
    # id would both command vehicle 2 and both speak for it to its neighbours
    dup = procs.module("agent2c", "agentd.daemon", "--id", "1-2", "-e", ep)
    assert exit_status(dup, 30) == 2, procs.log("agent2c")
    assert "agents 1-2 already flying" in procs.log("agent2c")
    assert hline_error(w) < 0.01


@pytest.mark.parametrize("clock", ["realtime", "lockstep"])
def test_simd_killed_and_restarted_resumes_every_vehicle(procs, watcher_factory, tmp_path,
                                                         clock):
    """SIGKILL of simd with the line held at 1 m, restarted a second later: it continues
    every vehicle from its agent's snapshot (none goes back to the ground) and the
    formation is below 1 cm again within 3 s."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    sc = start_fleet(procs, tmp_path, ep, "--clock", clock)
    w = watcher_factory(ep)
    w.wait_connected()
    publish_scenario(ep, sc)
    w.wait_for(lambda: hline_error(w) < 0.01, 60, "the line formed")
    t_before = w.status.t
    procs.kill("simd")
    time.sleep(1.0)
    for i in range(3):
        assert procs.procs[f"agent{i}"].poll() is None  # agents stay alive...
    w.wait_for(lambda: all("simd is gone" in procs.log(f"agent{i}") for i in range(3)), 10,
               "agents saying simd is gone")  # ...and say what they wait for
    with w.lock:
        w.states.clear()
        w.latest.clear()
    procs.module("simd2", "simd.daemon", "--scenario", str(sc), "--clock", clock, "-e", ep)
    w.wait_for(lambda: len(w.latest) == 3, 20, "states flowing again")
    flowing = time.monotonic()  # simd is up again (its start-up is not counted)
    w.wait_for(lambda: w.status is not None and w.status.resumed == [0, 1, 2], 10,
               "simd saying it resumed every vehicle")
    assert w.status.t >= t_before  # the clock went on, not back to 0
    w.wait_for(lambda: hline_error(w) < 0.01, 30, "the line again")
    back = time.monotonic() - flowing
    with w.lock:
        lowest = min(s.pos[2] for row in w.states.values() for s in row.values())
    assert lowest > 0.8, lowest  # nobody went back to the ground (they hold 1 m)
    assert back < 3.0, back
    assert "resumed vehicles [0, 1, 2]" in procs.log("simd2")
    # a second simd on the same fleet is refused: two would both feed every agent
    dup = procs.module("simd3", "simd.daemon", "--scenario", str(sc), "--clock", clock,
                       "-e", ep)
    assert exit_status(dup, 30) == 2, procs.log("simd3")
    assert "a simd already runs" in procs.log("simd3")
    assert hline_error(w) < 0.01


def test_a_second_agent_or_simd_is_refused_without_holding_up_a_lockstep_fleet(
        procs, watcher_factory, tmp_path):
    """A second `agentd --id 2` and a second simd started beside a flying lockstep fleet
    each stop with one line (exit 2), and the fleet never waits on them. Before, each
    subscribed to the fleet's hot key (sensors, commands) at start-up, took nothing while it
    checked, and once its channel was full held up every put to it: the fleet stalled (simd
    waited 3 s for the agent whose sensor could not be delivered) and the second process
    never finished its check."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    sc = tmp_path / "hold.toml"
    sc.write_text(HOLD.replace("duration = 600.0", "duration = 100000.0"))  # outlasts it
    harness.start_fleet(procs, ep, 3, simd_args=("--scenario", str(sc), "--clock",
                                                 "lockstep"))
    w = watcher_factory(ep)
    w.wait_connected()
    publish_scenario(ep, sc)
    w.wait_for(lambda: hline_error(w) < 0.01, 60, "the line formed")
    for name, module, args, says in (
            ("agent2b", "agentd.daemon", ("--id", "2"), "agent 2 already flying"),
            ("simd2", "simd.daemon", ("--scenario", str(sc), "--clock", "lockstep"),
             "a simd already runs")):
        t0 = w.status.t
        dup = procs.module(name, module, *args, "-e", ep)
        assert exit_status(dup, 30) == 2, procs.log(name)
        assert says in procs.log(name), procs.log(name)
        w.wait_for(lambda t0=t0: w.status.t > t0 + 10.0, 30, "the fleet flying on")
    assert "no command from" not in procs.log("simd"), procs.log("simd")
    assert all(procs.procs[p].poll() is None for p in ("simd", "agent0", "agent1", "agent2"))
    assert hline_error(w) < 0.01


def test_hung_agent_is_reported_dropped_and_rejoins(procs, watcher_factory, tmp_path):
    """Realtime, SIGSTOP of an agent (its liveliness token stays for 10 s): simd reports it
    silent within 1 s, its neighbours leave its data out after 0.5 s; SIGCONT: it answers
    again, is used again and the line re-forms."""
    ep, sc, w = flying_line(procs, watcher_factory, tmp_path)
    try:
        procs.kill("agent1", signal.SIGSTOP)
        stopped = time.monotonic()
        w.wait_for(lambda: w.status is not None and 1 in w.status.silent, 5,
                   "simd reporting agent 1 silent")
        reported = time.monotonic() - stopped
        dropped_at = time.time_ns() + 600_000_000

        def dropped():
            with w.lock:
                return all(s.stamp > dropped_at and 1 not in s.neighbours
                           for s in (w.latest[0], w.latest[2]))
        w.wait_for(dropped, 5, "agents 0 and 2 leaving agent 1 out")
        assert reported < 1.0 + 0.2, reported  # status every 0.1 s; 0.5 s silence
    finally:
        procs.kill("agent1", signal.SIGCONT)
    w.wait_for(lambda: 1 not in w.status.silent, 10, "agent 1 answering again")
    cont = time.time_ns()

    def used_again():
        with w.lock:
            return all(s.stamp > cont and 1 in s.neighbours for s in (w.latest[0], w.latest[2]))
    w.wait_for(used_again, 10, "agent 1 used again by its neighbours")
    w.wait_for(lambda: hline_error(w) < 0.01, 40, "the line formed again")


def test_meeting_point_holder_killed(procs, watcher_factory, tmp_path):
    ep, sc, w = flying_line(procs, watcher_factory, tmp_path)
    time.sleep(1.0)  # peers have linked directly by now
    procs.kill("router")
    with w.lock:
        w.latest.clear()
        n0 = len(w.states)
    time.sleep(3.0)
    with w.lock:
        n1 = len(w.states)
    assert n1 - n0 > 150  # states keep flowing between peers without the router
    assert hline_error(w) < 0.01
    # a newcomer waits for the meeting point; when a router is back it sees the fleet
    late = watcher_factory(ep)
    time.sleep(1.0)
    assert not late.latest
    procs.module("router2", "tools.cli", "router", "-l", ep)
    late.wait_for(lambda: len(late.latest) == 3, 20, "the fleet, seen through the new router")


def test_unconfigured_agent_stopped_after_its_router_stops_cleanly(procs):
    """An agentd still asking the fleet for its configuration, stopped a moment after its
    router: it printed a traceback ("Already mutably borrowed": its late-join thread's query
    raced the session's close) in 8 of 10 stops. Now it exits 0, its log clean."""
    for round_ in range(3):
        ep = f"tcp/127.0.0.1:{free_port()}"
        router = procs.module(f"router{round_}", "tools.cli", "router", "-l", ep)
        agent = procs.module(f"agent{round_}", "agentd.daemon", "--id", "1", "-e", ep)
        deadline = time.monotonic() + 30
        while "agent 1 up" not in procs.log(f"agent{round_}"):
            assert agent.poll() is None and time.monotonic() < deadline, \
                procs.log(f"agent{round_}")
            time.sleep(0.1)
        time.sleep(1.0)  # asking for a formation and a topology, every 0.25 s
        router.send_signal(signal.SIGINT)
        time.sleep(0.1 * round_)
        agent.send_signal(signal.SIGINT)
        assert exit_status(agent, 30) == 0, procs.log(f"agent{round_}")
        assert "Traceback" not in procs.log(f"agent{round_}"), procs.log(f"agent{round_}")
        assert exit_status(router, 30) is not None


def test_duplicates_that_never_saw_each_other_leave_one_each(procs, watcher_factory,
                                                              tmp_path):
    """Two simds and two agentd --id 1, each pair in two networks that do not know each other
    (two routers), so each passed its start-up check alone, as two started at the same
    moment do; then a third router joins the networks. Each process sees the other's claim,
    and of each pair the later claimant stops with one line (exit 2), the first flies on
    and the fleet forms its line. Before the claims both of each pair flew on."""
    ep1, ep2, ep3 = (f"tcp/127.0.0.1:{free_port()}" for _ in range(3))
    sc = tmp_path / "hold.toml"
    sc.write_text(HOLD)
    procs.module("router1", "tools.cli", "router", "-l", ep1)
    procs.module("router2", "tools.cli", "router", "-l", ep2)
    first = [("agent0", 0), ("agent1a", 1), ("agent2", 2)]
    for name, i in first:
        procs.module(name, "agentd.daemon", "--id", str(i), "-e", ep1)
    procs.module("simdA", "simd.daemon", "-n", "3", "--scenario", str(sc), "-e", ep1)
    harness.wait_until(lambda: all(" up (meeting point" in procs.log(n) for n, _ in first),
                       60, "the first network's agents up")
    procs.module("agent1b", "agentd.daemon", "--id", "1", "-e", ep2)
    procs.module("simdB", "simd.daemon", "-n", "3", "--scenario", str(sc), "-e", ep2)
    harness.wait_until(lambda: " up (meeting point" in procs.log("agent1b"), 60,
                       "the second agent 1 up")
    time.sleep(2.0)  # both simds past their own check, sending sensors
    both = ("simdA", "simdB", "agent1a", "agent1b")
    assert all(procs.procs[p].poll() is None for p in both), [procs.log(p) for p in both]
    procs.module("router3", "tools.cli", "router", "-l", ep3, "-e", ep1, "-e", ep2)
    for lose in ("simdB", "agent1b"):
        assert exit_status(procs.procs[lose], 30) == 2, procs.log(lose)
        assert "also runs in another process" in procs.log(lose), procs.log(lose)
    time.sleep(1.0)
    assert all(procs.procs[p].poll() is None for p in ("simdA", "agent1a"))
    w = watcher_factory(ep1)
    w.wait_connected()
    publish_scenario(ep1, sc)
    w.wait_for(lambda: hline_error(w) < 0.01, 60, "the line formed")
