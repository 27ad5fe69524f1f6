"""bus/node.py: asking every queryable (ask_all) keeps each sender's own word only; keys
received through a wildcard are declared once each, up to a bound; a token held elsewhere
(held_elsewhere) is told from the answers of a fleet still linking or a query that reached
nobody."""

import os
import time

import pytest
import zenoh

from fleetform.bus import keys
from fleetform.bus.messages import ConfigHeld, encode
from fleetform.bus.node import (
    CLAIMS_PENDING,
    HELD_QUIET,
    HELD_SETTLE,
    HELD_WAIT,
    Claims,
    KeyRoutes,
    TransmitBatching,
    ask_all,
    held_elsewhere,
    thread_names,
    transmit_threads,
    wait_queryable,
)
from fleetform.bus.session import make_config
from tests.conftest import free_port


def held(i: int) -> bytes:
    return encode(ConfigHeld(seq=1, t=0.0, stamp=time.time_ns(), id=i,
                             versions={"topology": [i + 1]}))


def test_ask_all_keeps_each_senders_own_answer_and_tells_the_rest():
    ep = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(make_config(connect=[], listen=[ep])) as fleet, \
            zenoh.open(make_config(connect=[ep])) as asker:
        answers = {
            keys.config_held(0): lambda q: q.reply(keys.config_held(0), held(0)),
            # agent 1 answers as agent 2: not its own word
            keys.config_held(1): lambda q: q.reply(keys.config_held(1), held(2)),
            keys.config_held(3): lambda q: q.reply(keys.config_held(3), b"{not json"),
            keys.config_held(4): lambda q: q.reply(keys.config_held(4), held(4)),
        }
        qs = [fleet.declare_queryable(k, f) for k, f in answers.items()]
        assert wait_queryable(asker, list(answers), 5.0)
        rejected: list[tuple[str, str]] = []
        got = ask_all(asker, keys.ALL_CONFIG_HELD, ConfigHeld, 2.0,
                      own_key=lambda h: keys.config_held(h.id),
                      on_reject=lambda key, why: rejected.append((key, why)))
        assert sorted(h.id for h in got) == [0, 4]
        assert sorted(k for k, _ in rejected) == [keys.config_held(1), keys.config_held(3)]
        # without own_key every answer that decodes counts, whatever its key
        assert sorted(h.id for h in ask_all(asker, keys.ALL_CONFIG_HELD, ConfigHeld,
                                            2.0)) == [0, 2, 4]
        for q in qs:
            q.undeclare()


def test_wait_queryable_waits_for_every_key_and_gives_up_when_one_is_missing():
    ep = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(make_config(connect=[], listen=[ep])) as fleet, \
            zenoh.open(make_config(connect=[ep])) as asker:
        q = fleet.declare_queryable(keys.vehicle(0), lambda q: None)
        assert wait_queryable(asker, keys.vehicle(0), 5.0)
        t0 = time.monotonic()
        assert not wait_queryable(asker, [keys.vehicle(0), keys.vehicle(1)], 0.5)
        assert time.monotonic() - t0 >= 0.5
        q.undeclare()


def test_key_routes_declares_each_key_once_up_to_its_limit():
    ep = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(make_config(connect=[], listen=[ep])) as session:
        sub = session.declare_subscriber("fleet/*/state", zenoh.handlers.FifoChannel(64))
        routes = KeyRoutes(session, limit=3)
        for i in (0, 1, 0, 1, 0):
            routes.seen(keys.state(i))
        assert len(routes) == 2  # a key seen again is not declared again
        routes.seen("fleet//bad")  # a string Zenoh refuses as a key: no exception
        assert len(routes) == 3  # (remembered, so it is not tried again)
        routes.seen(keys.state(2))  # past the limit: left undeclared
        assert len(routes) == 3
        # declared keys still deliver as before
        session.put(keys.state(1), b"x")
        deadline = time.monotonic() + 2.0
        while (sample := sub.try_recv()) is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert sample is not None and str(sample.key_expr) == keys.state(1)


@pytest.mark.skipif(not hasattr(os, "SCHED_BATCH"), reason="Linux scheduling policies")
def test_transmit_batching_sets_the_policy_of_zenohs_transmit_threads_only():
    """Lockstep: every tx-* thread SCHED_BATCH (a put no longer preempts its putter), and
    no other thread; realtime: back to SCHED_OTHER."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(make_config(connect=[], listen=[ep])) as a, \
            zenoh.open(make_config(connect=[ep])) as b:
        got = []
        b.declare_subscriber("test/tx", lambda s: got.append(s))
        deadline = time.monotonic() + 10
        while not got and time.monotonic() < deadline:  # a link, so a transmit runtime
            a.put("test/tx", b"x")
            time.sleep(0.05)
        tx = transmit_threads()
        assert got and tx
        others = [t for t in thread_names() if t not in tx]
        batching = TransmitBatching(every=0.0)
        try:
            batching.keep(True, time.monotonic())
            assert {os.sched_getscheduler(t) for t in tx} == {os.SCHED_BATCH}
            assert os.SCHED_BATCH not in {os.sched_getscheduler(t) for t in others
                                          if os.path.exists(f"/proc/self/task/{t}")}
        finally:
            batching.keep(False, time.monotonic())
        assert {os.sched_getscheduler(t) for t in tx} == {os.SCHED_OTHER}


def test_a_zenoh_error_is_said_without_its_rust_sources():
    import zenoh

    from fleetform.bus.node import zenoh_message
    raw = ("Can not create a new TCP listener bound to tcp/127.0.0.1:7447: [127.0.0.1:7447: "
           "Address already in use (os error 98) at /root/.cargo/git/checkouts/zenoh-9c599d5e"
           "f3e0480e/cc83980/io/zenoh-link-commons/src/tcp.rs:61.] at /root/.cargo/git/"
           "checkouts/zenoh-9c599d5ef3e0480e/cc83980/io/zenoh-links/zenoh-link-tcp/src/"
           "unicast.rs:338.")
    said = zenoh_message(zenoh.ZError(raw))
    assert said.startswith("Can not create a new TCP listener bound to tcp/127.0.0.1:7447: "
                           "[127.0.0.1:7447: Address already in use (os error 98)]")
    assert ".rs:" not in said and ".cargo" not in said and "pick another port" in said


class ScriptedFleet:
    """Liveliness answers given in turn (the last one repeats), on a fake clock that each
    answer and each pause move on by 0.1 s."""

    def __init__(self, *answers: set[str]) -> None:
        self.answers = list(answers)
        self.t = 0.0
        self.asked = 0

    def ask(self) -> set[str]:
        self.t += 0.1
        self.asked += 1
        return self.answers[min(self.asked, len(self.answers)) - 1]

    def sleep(self, s: float) -> None:
        self.t += s

    def held(self) -> list[str]:
        return held_elsewhere(None, lambda k: k == SIMD, 0.0, lambda: False, ask=self.ask,
                              now=lambda: self.t, sleep=self.sleep)


SIMD = keys.SIMD_ALIVE
AGENTS = {f"fleet/alive/agent/{i}" for i in range(3)}


def test_held_elsewhere_is_not_fooled_by_an_empty_answer_among_full_ones():
    """Measured under load: a simd's token in every answer for a second, then one empty
    answer; the old rule took it for the token gone and a second simd started."""
    fleet = ScriptedFleet(*[AGENTS | {SIMD}] * 10, set(), AGENTS | {SIMD})
    assert fleet.held() == [SIMD]
    assert fleet.t >= HELD_SETTLE + HELD_WAIT  # given the whole wait to go: it did not


def test_held_elsewhere_is_not_fooled_by_one_partial_answer():
    """Measured under load, rarely: an answer naming one agent only, among full ones."""
    fleet = ScriptedFleet(*[AGENTS | {SIMD}] * 5, {"fleet/alive/agent/1"}, AGENTS | {SIMD})
    assert fleet.held() == [SIMD]


def test_held_elsewhere_waits_out_partial_answers_of_a_fresh_session():
    """Measured right after linking: nothing, an answer naming one agent, then all agents
    without the simd held by another peer, and the simd with the next (the peers' direct
    links forming one by one)."""
    fleet = ScriptedFleet(set(), {"fleet/alive/agent/1"}, AGENTS, AGENTS | {SIMD})
    assert fleet.held() == [SIMD]


def test_held_elsewhere_says_none_once_two_answers_after_settling_lack_it():
    fleet = ScriptedFleet(AGENTS)
    assert fleet.held() == []
    assert HELD_SETTLE <= fleet.t < HELD_SETTLE + 0.6 and fleet.asked >= 2


def test_held_elsewhere_lets_a_killed_processs_token_go():
    """A simd killed a moment ago: its token is in the first answers, then gone."""
    fleet = ScriptedFleet(*[AGENTS | {SIMD}] * 12, AGENTS)
    assert fleet.held() == []
    assert fleet.t < 3.0


def test_held_elsewhere_to_an_empty_fleet_says_none_after_settling():
    fleet = ScriptedFleet(set())
    assert fleet.held() == []
    assert HELD_QUIET <= fleet.t < HELD_QUIET + 0.5


def test_claims_stop_the_later_of_two_and_never_the_earlier():
    """Two processes claiming one role (a simd, an agent of one host) see each other's
    claims whichever declared first; only the later claimant is told it lost. A younger
    claim on another role, or in another grammar, changes nothing."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(make_config(connect=[], listen=[ep])) as first, \
            zenoh.open(make_config(connect=[ep])) as second:
        told: list[str] = []
        # the later claimant declares first: the order of declaring does not matter
        late = Claims(second, [keys.agent_alive(1), keys.agent_alive(2)],
                      lambda: told.append("late"), started_ns=2_000, grace=0.3)
        early = Claims(first, [keys.agent_alive(2)],
                       lambda: told.append("early"), started_ns=1_000, grace=0.3)
        other = Claims(first, [keys.agent_alive(5)],
                       lambda: told.append("other"), started_ns=500, grace=0.3)
        odd = first.liveliness().declare_token(f"{keys.agent_alive(1)}/0-x")
        deadline = time.monotonic() + 5
        while not told and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.3)  # anything else to be told has been
        assert told == ["late"]
        assert late.lost == (keys.agent_alive(2), early.instance)
        assert early.lost is None and other.lost is None
        assert "agent 2 also runs in another process at X" in late.why("X")
        for c in (late, early, other):
            c.undeclare()
        odd.undeclare()


def test_an_older_claim_that_goes_within_its_grace_leaves_the_role_to_the_newcomer():
    """A process restarted a moment after a crash may still see its old self's claim: it
    waits (settle) for it to go, as held_elsewhere waits for an old token, and keeps the
    role; a claim still there after the grace makes it the loser."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(make_config(connect=[], listen=[ep])) as old, \
            zenoh.open(make_config(connect=[ep])) as new:
        told: list[str] = []
        gone = Claims(old, [keys.SIMD_ALIVE], lambda: told.append("old"),
                      started_ns=1_000, grace=1.0)
        fresh = Claims(new, [keys.SIMD_ALIVE], lambda: told.append("new"),
                       started_ns=2_000, grace=1.0)
        deadline = time.monotonic() + 5
        while not fresh._older and time.monotonic() < deadline:
            time.sleep(0.01)
        assert fresh._older  # it saw the old claim ...
        gone.undeclare()  # ... which goes within the grace
        fresh.settle(lambda: False)
        time.sleep(1.2)
        assert told == [] and fresh.lost is None
        stays = Claims(old, [keys.SIMD_ALIVE], lambda: None,
                       started_ns=1_500, grace=1.0)
        t0 = time.monotonic()
        deadline = t0 + 5
        while not fresh._older and time.monotonic() < deadline:
            time.sleep(0.01)
        fresh.settle(lambda: False)  # the verdict: it stayed through the grace
        assert told == ["new"] and fresh.lost == (keys.SIMD_ALIVE, stays.instance)
        assert time.monotonic() - t0 >= 0.9
        for c in (fresh, stays):
            c.undeclare()


def test_invented_older_claims_start_a_bounded_number_of_timers():
    """A peer declaring many older claims on a process's role starts at most CLAIMS_PENDING
    grace timers (threads) in it; the process still loses when they stay."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(make_config(connect=[], listen=[ep])) as peer, \
            zenoh.open(make_config(connect=[ep])) as mine:
        told: list[str] = []
        claims = Claims(mine, [keys.SIMD_ALIVE], lambda: told.append("lost"),
                        started_ns=10 ** 18, grace=1.5)
        invented = [peer.liveliness().declare_token(
            f"{keys.SIMD_ALIVE}/{keys.claim_instance(k, 'a')}") for k in range(3 * CLAIMS_PENDING)]
        deadline = time.monotonic() + 5
        while len(claims._older) < CLAIMS_PENDING and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.2)
        assert len(claims._older) == CLAIMS_PENDING
        claims.settle(lambda: False)
        assert told == ["lost"]
        claims.undeclare()
        for tok in invented:
            tok.undeclare()
