"""tools/harness.py: what a fresh session can know of a fleet's tokens."""

import time

import zenoh

from fleetform.bus.session import make_config
from fleetform.tools.harness import Tokens, free_port


def test_tokens_know_when_they_have_heard_every_token_a_query_finds():
    """What change commands settle on: the set is complete once it holds every agent token
    a liveliness query finds (and nothing under another key); one missing a token is not."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(make_config(connect=[], listen=[ep])) as a, \
            zenoh.open(make_config(connect=[ep])) as b:
        tokens = [a.liveliness().declare_token(k) for k in
                  ("fleet/alive/agent/4", "fleet/alive/agent/7", "fleet/alive/simd")]
        heard = Tokens(b, "fleet/alive/agent/*")
        deadline = time.monotonic() + 10
        while not (heard.ids() == {4, 7} and heard.heard_all()) \
                and time.monotonic() < deadline:
            time.sleep(0.1)
        assert heard.ids() == {4, 7} and heard.heard_all()
        heard.keys.discard("fleet/alive/agent/7")  # as if its token had not arrived yet
        assert not heard.heard_all()
        heard.close()
        for t in tokens:
            t.undeclare()
