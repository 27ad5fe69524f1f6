"""The dashboard's zenoh side: it watches the agents' view stream, and falls back to their
full state streams when a flying fleet publishes no views (agents run with --view-every 0)."""

import contextlib
import time

import zenoh

from fleetform.bus import keys
from fleetform.bus.messages import SimStatus, State, encode
from fleetform.bus.session import make_config
from fleetform.tools.dash.app import FALLBACK_TICKS, DashFeed
from fleetform.tools.dash.model import FleetModel
from tests.conftest import free_port


def state(i, tick, seq):
    return State(seq=seq, t=tick / 100, stamp=time.time_ns(), id=i, tick=tick,
                 pos=(float(i), 0.0, 1.0), vel=(0.0, 0.0, 0.0), acc=(0.0, 0.0, 0.0),
                 att=(0.0, 0.0, 0.0), topology_version=0, formation_version=0)


def status(tick, seq):
    return SimStatus(seq=seq, t=tick / 100, stamp=time.time_ns(), clock="lockstep", tick=tick,
                     physics_hz=1000, control_hz=100, rtf=1.0, vehicles=[0], live_agents=[0])


@contextlib.contextmanager
def watched_fleet():
    """A session standing for the fleet and a DashFeed watching it: (fleet, model, feed)."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(make_config(connect=[], listen=[ep])) as fleet, \
            zenoh.open(make_config(connect=[ep])) as viewer:
        model = FleetModel(ep)
        feed = DashFeed(viewer, model)
        feed._fetched = time.monotonic() + 1e9  # no configuration queries: nobody serves them
        yield fleet, model, feed


def fly(views: bool, ticks: int, alive: bool = True):
    """A fake fleet of one agent (with its liveliness token, if ``alive``) publishing states
    (and every 10th as a view, if asked) and sim status, watched by a DashFeed; returns the
    model and the feed."""
    with watched_fleet() as (fleet, model, feed):
        pub_state, pub_view = fleet.declare_publisher(keys.state(0)), \
            fleet.declare_publisher(keys.view(0))
        pub_status = fleet.declare_publisher(keys.SIM_STATUS)
        token = fleet.liveliness().declare_token(keys.agent_alive(0)) if alive else None
        time.sleep(0.5)  # subscriptions reach the publisher
        for tick in range(ticks):
            pub_state.put(encode(state(0, tick, tick + 1)))
            if views and tick % 10 == 0:
                pub_view.put(encode(state(0, tick, tick // 10 + 1)))
            if tick % 10 == 0:
                pub_status.put(encode(status(tick, tick // 10 + 1)))
                time.sleep(0.02)
                feed.drain(time.time())
        time.sleep(0.3)
        feed.drain(time.time())
        if token is not None:
            token.undeclare()
        return model, feed


def test_watches_the_view_stream():
    model, feed = fly(views=True, ticks=3 * FALLBACK_TICKS)
    a = model.agents[0]
    assert feed.states is None and feed.views is not None
    assert a.state is not None and a.state.tick % 10 == 0
    assert not any("no fleet/<id>/view" in e.text for e in model.events)


def test_falls_back_to_full_states_without_views():
    model, feed = fly(views=False, ticks=3 * FALLBACK_TICKS)
    assert feed.views is None and feed.states is not None
    assert any("no fleet/<id>/view" in e.text for e in model.events)
    # after the switch, every state arrives (not only every 10th)
    assert model.agents[0].state.tick == 3 * FALLBACK_TICKS - 1


def test_no_fall_back_while_no_agent_is_up():
    """simd ticking on its own (agents not started yet) is no reason to take full states."""
    model, feed = fly(views=False, ticks=3 * FALLBACK_TICKS, alive=False)
    assert feed.views is not None and feed.states is None


def test_a_configuration_put_it_missed_is_learned_by_asking_again(monkeypatch):
    """A command's session can put before it knows the dashboard's subscriber: the dashboard
    then never receives that put, but every agent holds the change. It asks again now and
    then, and shows it."""
    from fleetform.bus.messages import FaultRule, Faults, Topology
    from fleetform.bus.node import serve_configs
    from fleetform.tools.dash import app

    monkeypatch.setattr(app, "REFETCH", 0.2, raising=False)
    ring = Topology(seq=1, t=0.0, stamp=0, version=1, name="ring", n=2, edges=[(0, 1), (1, 0)])
    held = {"topology": [ring], "formation": [], "reference": [], "faults": []}
    ep = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(make_config(connect=[], listen=[ep])) as fleet, \
            zenoh.open(make_config(connect=[ep])) as viewer:
        _qs = serve_configs(fleet, lambda kind: list(held[kind]))
        model = FleetModel(ep)
        feed = DashFeed(viewer, model)
        time.sleep(0.5)
        feed.drain(time.time())
        assert 1 in model.topologies and not model.faults
        # the fleet now holds a fault rule that was never put where the dashboard hears it
        held["faults"].append(Faults(seq=1, t=0.0, stamp=0, version=9, rules=[
            FaultRule(dst=0, loss=1.0)]))
        deadline = time.monotonic() + 10
        while not model.faults and time.monotonic() < deadline:
            time.sleep(0.1)
            feed.drain(time.time())
        assert 9 in model.faults


def test_a_state_on_a_key_not_its_agents_is_not_shown():
    """Agent 0's state on agent 1's view key (or on a key in no agent's form) is nobody's: the
    dashboard (and fleet foxglove, which reads through the same feed) counts it rejected and
    shows agent 0 where its own key puts it."""
    with watched_fleet() as (fleet, model, feed):
        own, other = fleet.declare_publisher(keys.view(0)), fleet.declare_publisher(keys.view(1))
        odd = fleet.declare_publisher("fleet/00/view")
        time.sleep(0.5)  # subscriptions reach the publisher
        own.put(encode(state(0, 0, 1)))
        forged = state(0, 10, 2)
        forged.pos = (9.0, 9.0, 9.0)
        other.put(encode(forged))
        odd.put(encode(forged))
        deadline = time.monotonic() + 10
        while len(model.rejected) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
            feed.drain(time.time())
    assert model.agents[0].state.pos != (9.0, 9.0, 9.0) and 1 not in model.agents
    assert {"dash:fleet/1/view", "dash:fleet/00/view"} <= set(model.rejected)
