"""A tool's view of a running fleet (tools/client.py): what the launcher's summary is made of."""

import time

import zenoh

from fleetform.bus import keys
from fleetform.bus.messages import encode
from fleetform.bus.session import make_config
from fleetform.tools.client import StateLog
from tests.conftest import free_port
from tests.tools.test_dash_app import state


def test_the_state_log_keeps_only_states_heard_on_their_agents_keys():
    """The summary of `fleet up` is built from the views: one on a key not its agent's
    (agent 0's on agent 1's key, or on fleet/00/view) counts for nobody."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(make_config(connect=[], listen=[ep])) as fleet, \
            zenoh.open(make_config(connect=[ep])) as tool:
        log = StateLog(tool, 2)
        pubs = {k: fleet.declare_publisher(k) for k in (keys.view(0), keys.view(1),
                                                        "fleet/00/view")}
        time.sleep(0.5)  # subscriptions reach the publisher
        pubs[keys.view(0)].put(encode(state(0, 0, 1)))
        forged = state(0, 10, 2)
        forged.pos = (9.0, 9.0, 9.0)
        pubs[keys.view(1)].put(encode(forged))
        pubs["fleet/00/view"].put(encode(forged))
        deadline = time.monotonic() + 10
        while len(log._raw) < 3 and time.monotonic() < deadline:
            time.sleep(0.05)
            log.poll()
        assert len(log._raw) == 3  # all three heard
        latest, run = log.latest, log.run([])
        log.close()
    assert set(latest) == {0} and latest[0].pos == (0.0, 0.0, 1.0)
    assert set(run.states) == {0} and run.states[0][0].pos == (0.0, 0.0, 1.0)
