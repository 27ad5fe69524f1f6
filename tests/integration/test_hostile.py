"""A flight under a flood of malformed input on every key the fleet subscribes: it flies
exactly as without it (bit for bit, in lockstep), every daemon stays up, and the rejections
are counted in the daemons' status. The fleet runs a host of two agents (0, 1: batched
sensors and commands) and a lone agent (2: its own keys), so every kind of key is hit."""


import sys

import numpy as np
import pytest

from fleetform.bus.messages import DecodeError, State, decode
from fleetform.scenarios import scenario as scenarios
from fleetform.tools.mcapio import records
from fleetform.tools.offline import fly
from tests.conftest import free_port
from tests.integration.conftest import recorded_positions

pytestmark = pytest.mark.integration


def flying_paper(procs, watcher_factory, rec, *up_args):
    """A router, a watcher on it and `fleet up` of the paper in lockstep for 30 s recorded to
    ``rec``, flying: (endpoint, watcher, the fleet up process)."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    procs.module("router", "tools.cli", "router", "-l", ep)
    w = watcher_factory(ep)
    w.wait_connected()
    fleet = procs.module("fleet", "tools.cli", "up", "--clock", "lockstep", "--no-router", "-q",
                         "--duration", "30", "--meeting", ep, "--record", str(rec), *up_args)
    w.wait_for(lambda: w.status is not None and w.status.t > 0.5, 60, "the fleet flying")
    return ep, w, fleet


def test_flood_of_garbage_changes_nothing(procs, watcher_factory, tmp_path):
    rec = tmp_path / "hostile.mcap"
    ep, w, fleet = flying_paper(procs, watcher_factory, rec, "--agents-per-process", "2")
    flood = procs.start("hostile", [sys.executable, "-m", "tests.hostile", ep, "60", "1500", "3"])
    assert fleet.wait(300) == 0, procs.log("fleet")
    flood_alive_at_end = flood.poll() is None
    procs.kill("hostile")
    status = w.status
    states = {}
    for r in records(rec):
        if r.topic.endswith("/state"):
            try:
                st = decode(r.data, State)
            except DecodeError:
                continue  # the garbage was recorded too, bytes as received
            if st.stamp > 1 and r.topic == f"fleet/{st.id}/state":  # the agents' own
                states.setdefault(st.tick, {})[st.id] = st
    ticks = sorted(k for k, row in states.items() if len(row) == 3)
    assert ticks == list(range(3000))  # every agent answered every tick: all stayed up
    pos = np.array([[states[k][i].pos for i in range(3)] for k in ticks])
    ref = fly(scenarios.load("paper"), duration=30.0)
    assert np.array_equal(pos, ref.pos)  # no garbage reached any control input
    rejected = {}
    for row in (states[ticks[-1]][i].rejected for i in range(3)):
        for k, v in row.items():
            rejected[k] = rejected.get(k, 0) + v
    assert any(k.endswith("/sensor") for k in rejected)
    assert any(k.endswith("/state") for k in rejected)
    assert any(k in ("fleet/topology", "fleet/formation", "fleet/reference", "fleet/faults")
               for k in rejected)
    assert status is not None and any(k.endswith("/cmd") for k in status.rejected)
    # the flood was still running when the fleet finished: it really flew under it
    assert flood_alive_at_end


def test_odd_liveliness_tokens_stop_no_daemon_from_starting(procs, tmp_path):
    """Tokens that look like an agent's and are not (superscript and Arabic-Indic digits, a
    leading zero, a host range that is no host's) are nobody's: an agentd asking who holds
    its id read them with int() and exited ("invalid literal for int()"), so one peer's
    odd token kept every agent from starting."""
    import time

    import zenoh

    from fleetform.bus.session import make_config
    from tests.hostile import ODD_TOKENS

    ep = f"tcp/127.0.0.1:{free_port()}"
    procs.module("router", "tools.cli", "router", "-l", ep)
    with zenoh.open(make_config(connect=[ep])) as s:
        held = [s.liveliness().declare_token(k) for k in ODD_TOKENS]
        agent = procs.module("agent1", "agentd.daemon", "--id", "1", "-e", ep)
        host = procs.module("host", "agentd.daemon", "--id", "0,2", "-e", ep)
        sim = procs.module("simd", "simd.daemon", "-n", "3", "-e", ep)
        deadline = time.monotonic() + 60
        while not all(w in procs.log(name) for name, w in
                      (("agent1", "agent 1 up"), ("host", "2 agents 0,2 up"),
                       ("simd", "3 vehicles"))):
            for p, name in ((agent, "agent1"), (host, "host"), (sim, "simd")):
                assert p.poll() is None, procs.log(name)
            assert time.monotonic() < deadline, procs.log("agent1") + procs.log("simd")
            time.sleep(0.2)
        time.sleep(1.0)  # the tokens' callbacks have run in every daemon
        for p, name in ((agent, "agent1"), (host, "host"), (sim, "simd")):
            assert p.poll() is None, procs.log(name)
            assert "Traceback" not in procs.log(name), procs.log(name)
        for t in held:
            t.undeclare()


def test_a_peer_copying_a_hosted_agents_token_changes_nothing(procs, watcher_factory, tmp_path):
    """A peer declares agent 1's own token and undeclares it, 25 times a second, while a host of
    the three agents flies the paper: Zenoh tells the holder of a token that it went when a
    copy of it goes (measured: the holder's own subscriber gets the DELETE, other sessions
    nothing), so agents 0 and 2 dropped their co-hosted neighbour 1 for the rest of the
    flight. A host's own agents live as long as it does: the run is bit for bit the
    in-process fleet."""
    import time

    import zenoh

    from fleetform.bus import keys
    from fleetform.bus.session import make_config

    rec = tmp_path / "copy.mcap"
    ep, _w, fleet = flying_paper(procs, watcher_factory, rec)
    copies = 0
    with zenoh.open(make_config(connect=[ep])) as s:
        while fleet.poll() is None and copies < 5000:
            token = s.liveliness().declare_token(keys.agent_alive(1))
            time.sleep(0.02)
            token.undeclare()
            copies += 1
            time.sleep(0.02)
    assert fleet.wait(300) == 0, procs.log("fleet")
    # the copy came and went many times during the flight (30 sim s: 1.5 s of wall time at
    # 20x, the fastest lockstep measured here)
    assert copies >= 10, copies
    ref = fly(scenarios.load("paper"), duration=30.0)
    assert np.array_equal(recorded_positions(rec), ref.pos)
