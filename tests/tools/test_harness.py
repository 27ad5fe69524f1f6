"""tools/harness.py: what a fresh session can know of a fleet's tokens."""

import time

import zenoh

from fleetform.bus.session import make_config
from fleetform.tools.harness import free_port, live_ids


def test_a_liveliness_query_finds_every_token_already_declared():
    """What change commands settle on: a query answered with every agent token the other
    session holds (and nothing under another key)."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(make_config(connect=[], listen=[ep])) as a, \
            zenoh.open(make_config(connect=[ep])) as b:
        tokens = [a.liveliness().declare_token(k) for k in
                  ("fleet/alive/agent/4", "fleet/alive/agent/7", "fleet/alive/simd")]
        deadline = time.monotonic() + 10
        while (got := live_ids(b, "fleet/alive/agent/*")) != {4, 7} \
                and time.monotonic() < deadline:
            time.sleep(0.1)
        assert got == {4, 7}
        for t in tokens:
            t.undeclare()
