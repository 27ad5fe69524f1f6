"""Commands an operator can trust: each one exits 0 only when every live agent holds it, two
operators at once never pick the same version, and at the end every agent flies the last
configuration. Under load: a busy loop takes one core for the whole test."""

import argparse
import re
import subprocess
import sys
import threading
import time

import pytest
import zenoh

from fleetform.bus.messages import describe_version
from fleetform.bus.node import fetch_configs
from fleetform.bus.session import make_config
from fleetform.tools.harness import module_argv
from tests.conftest import free_port
from tests.integration.test_crashes import publish_scenario, start_fleet

pytestmark = [pytest.mark.integration, pytest.mark.realtime]

BUSY = "import time\nt = time.time()\nwhile time.time() - t < 240:\n    pass\n"


def operator(ep, commands, results):
    for argv in commands:
        r = subprocess.run(module_argv("tools.cli", *argv, "-e", ep, "--timeout", "20"),
                           capture_output=True, text=True, timeout=90)
        results.append((argv, r.returncode, r.stdout + r.stderr))


def test_twenty_commands_from_two_operators_under_load(procs, watcher_factory, tmp_path):
    ep = f"tcp/127.0.0.1:{free_port()}"
    sc = start_fleet(procs, tmp_path, ep)
    w = watcher_factory(ep)
    w.wait_connected()
    publish_scenario(ep, sc)
    w.wait_for(lambda: len(w.latest) == 3 and all(s.formation_version for s in
                                                  w.latest.values()), 30, "a configured fleet")
    procs.start("busy", [sys.executable, "-c", BUSY])
    forms, topos = ["vline", "hline", "line"], ["L2", "L1", "biring"]
    a = [["formation", forms[k % 3]] if k % 2 == 0 else ["topology", topos[k % 3]]
         for k in range(10)]
    b = [["topology", topos[k % 3]] if k % 2 == 0 else ["formation", forms[(k + 1) % 3]]
         for k in range(10)]
    results_a, results_b = [], []
    # each operator issues ten back to back, both at once
    ta = threading.Thread(target=operator, args=(ep, a, results_a))
    tb = threading.Thread(target=operator, args=(ep, b, results_b))
    ta.start()
    tb.start()
    ta.join(600)
    tb.join(600)
    results = results_a + results_b
    assert len(results) == 20
    for argv, rc, out in results:
        # held by every agent; a change the other operator's outran at the same moment
        # (newer, applying no later) is never in force, and the command says so
        assert "applied by 3/3 agents" in out, (argv, out)
        assert rc == 0 or "not in force: the agents hold a newer version" in out, (argv, out)
    # versions never collided: every published version is distinct and held by all
    with zenoh.open(make_config(connect=[ep])) as s:
        # a session just opened may ask before it knows the agents' queryables: ask again
        deadline = time.monotonic() + 30
        while not all((known := fetch_configs(s)).get(k) for k in ("topology", "formation")):
            assert time.monotonic() < deadline, "no agent answered with its configuration"
            time.sleep(0.2)
    versions = [m.version for ms in known.values() for m in ms]
    assert len(versions) == len(set(versions))
    last_topo = max(m.version for m in known["topology"])
    last_form = max(m.version for m in known["formation"])
    t_last = max(m.t_apply for ms in known.values() for m in ms)
    w.wait_for(lambda: all(s.t > t_last + 0.1 for s in w.latest.values()), 30,
               "the last change in force")
    with w.lock:
        latest = dict(w.latest)
    for i, st in latest.items():
        assert (st.topology_version, st.formation_version) == (last_topo, last_form), i


def test_a_command_to_a_fleet_with_nobody_listening_fails_in_one_line():
    """No agent running: nothing confirms, so the command says so and exits 1 (it does not
    print success for a change nobody holds)."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(make_config(connect=[], listen=[ep], mode="router")):
        r = subprocess.run(module_argv("tools.cli", "formation", "vline", "--at", "1", "-e", ep,
                                       "--timeout", "2"),
                           capture_output=True, text=True, timeout=60)
    assert r.returncode != 0
    assert "no fleet answers" in r.stderr or "not confirmed" in r.stdout, r.stdout + r.stderr


def test_finding_no_fleet_is_bounded_by_the_timeout():
    """--timeout bounds the whole command, finding the fleet included: with nobody at the
    meeting point it says it cannot reach it; with a router and no fleet, that no fleet
    answers. (It used to say so after about 7 s of fixed waits whatever --timeout was; the
    bound here is loose, the message is what fails on the old code.)"""
    from fleetform.tools.change import Change, add_parsers
    parser = argparse.ArgumentParser()
    add_parsers(parser.add_subparsers(dest="cmd"))
    ep = f"tcp/127.0.0.1:{free_port()}"
    args = parser.parse_args(["formation", "vline", "-e", ep, "--timeout", "1"])
    with zenoh.open(make_config(connect=[ep])) as session:
        start = time.monotonic()
        with pytest.raises(ValueError, match="cannot reach .* within 1 s"):
            Change(session, args)
        assert time.monotonic() - start < 4.0
    with zenoh.open(make_config(connect=[], listen=[ep], mode="router")), \
            zenoh.open(make_config(connect=[ep])) as session:
        start = time.monotonic()
        with pytest.raises(ValueError, match="no fleet answers"):
            Change(session, args).fleet_size()
        assert time.monotonic() - start < 4.0


def configured_lockstep_fleet(procs, watcher_factory, tmp_path):
    """A lockstep fleet of three flying the hold scenario another process published, and a
    watcher on it: (endpoint, watcher)."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    sc = start_fleet(procs, tmp_path, ep, "--clock", "lockstep")
    w = watcher_factory(ep)
    w.wait_connected()
    publish_scenario(ep, sc)
    w.wait_for(lambda: len(w.latest) == 3 and all(s.formation_version for s in
                                                  w.latest.values()), 30, "a configured fleet")
    return ep, w


def test_every_confirmed_change_is_the_one_in_force(procs, watcher_factory, tmp_path):
    """A command that says "applied" is in force once its t_apply has come: its version is
    the one every agent flies. (A version picked below one the fleet holds, say by a
    session that asked before it knew the agents, would be stored and confirmed, and never
    be used: the newest version wins.) Each command is a fresh process, right after the
    scenario another process published.

    And it applies at the t it prints: every agent's first state from then on flies it. In
    lockstep the fleet outruns the sim time a command reads (sim/status, every 0.1 s of
    wall time, is up to two sim seconds old at 20x); a command that took the status's t
    as now named a moment already past, and the agents switched on arrival, up to two sim
    seconds late (``tools.change.apply_time``)."""
    ep, w = configured_lockstep_fleet(procs, watcher_factory, tmp_path)
    for name in ["vline", "hline", "line", "vline", "hline"]:
        r = subprocess.run(module_argv("tools.cli", "formation", name, "-e", ep,
                                       "--timeout", "20"),
                           capture_output=True, text=True, timeout=90)
        assert r.returncode == 0 and "applied by 3/3 agents" in r.stdout, r.stdout + r.stderr
        m = re.search(r"formation v(\S+): applied by 3/3 agents \(applies at t=([\d.]+) s\)",
                      r.stdout)
        assert m, r.stdout
        version, t_apply = m.group(1), float(m.group(2))
        w.wait_for(lambda t_apply=t_apply: len(w.latest) == 3 and
                   all(s.t > t_apply + 0.02 for s in w.latest.values()), 30,
                   f"t past {t_apply}")

        with w.lock:  # each agent's first state two ticks after t_apply
            first = {i: min((s for s in (w.states[k].get(i) for k in w.states)
                             if s is not None and s.t >= t_apply + 0.02), key=lambda s: s.t)
                     for i in range(3)}
        flown = {i: (round(s.t, 2), describe_version(s.formation_version))
                 for i, s in first.items()}
        assert {v for _, v in flown.values()} == {version}, (name, version, t_apply, flown)
    # a sim time the fleet has flown past is applied, and the operator is told it is past
    r = subprocess.run(module_argv("tools.cli", "formation", "line", "--at", "0.5", "-e", ep,
                                   "--timeout", "20"), capture_output=True, text=True, timeout=90)
    assert r.returncode == 0 and "applied by 3/3 agents" in r.stdout, r.stdout + r.stderr
    assert "--at 0.5 is already past" in r.stderr, r.stderr
    # a fault rule that would match no link of this fleet of three is refused, not published
    for argv in (["--to", "3"], ["--link", "sensor", "--from", "1"]):
        r = subprocess.run(module_argv("tools.cli", "faults", "set", "--loss", "0.5", *argv,
                                       "-e", ep, "--timeout", "20"),
                           capture_output=True, text=True, timeout=90)
        assert r.returncode == 2 and "this rule would match no link" in r.stderr, r.stderr


def test_a_change_picked_below_the_fleets_newest_says_it_is_not_in_force(
        procs, watcher_factory, tmp_path, monkeypatch, capsys):
    """The last line of defence: a command whose session knew nothing of the fleet's
    configuration (its queries went out before it knew the agents) picks a version below
    the one in force. It must not exit 0: it names the newer version and fails."""
    from fleetform.tools import change
    from fleetform.tools.cli import build_parser

    ep, w = configured_lockstep_fleet(procs, watcher_factory, tmp_path)
    real_fetch, calls = change.fetch_configs, []

    def first_reaches_no_one(*a, **k):  # the session's first question, sent too early
        calls.append(a)
        return {} if len(calls) == 1 else real_fetch(*a, **k)
    monkeypatch.setattr(change, "fetch_configs", first_reaches_no_one)
    monkeypatch.setattr(change.Change, "_settle", lambda self, timeout=0: {})
    args = build_parser().parse_args(["formation", "vline", "-e", ep, "--timeout", "20"])
    assert args.func(args) == 1
    out = capsys.readouterr().out
    assert "applied by 3/3 agents" in out  # held by all...
    assert "formation: not in force: the agents hold a newer version" in out, out  # ...not used
