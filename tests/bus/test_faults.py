import numpy as np
import pytest

from fleetform.bus.faults import FaultyLink, LinkSet, matching_rule, rule_problem
from fleetform.bus.messages import FaultRule, Faults


def faults(*rules, seed=0):
    return Faults(seq=1, t=0, stamp=0, version=1, rules=list(rules), seed=seed)


def push(link, f, n=2000, dt=0.01):
    for seq in range(1, n + 1):
        link.offer(seq, seq, seq * dt, f)


def delivered(link, t=1e9):
    return link.due(t)


def test_no_rule_passes_everything_in_order():
    link = FaultyLink("state", 1, 0)
    push(link, None, 100)
    assert delivered(link) == list(range(1, 101))


def test_loss_rate_and_reproducibility():
    f = faults(FaultRule(loss=0.3), seed=7)
    a, b = FaultyLink("state", 1, 0), FaultyLink("state", 1, 0)
    push(a, f)
    push(b, f)
    got = delivered(a)
    assert got == delivered(b)  # same seed, same link: the same messages survive
    assert abs(1 - len(got) / 2000 - 0.3) < 0.04
    c = FaultyLink("state", 2, 0)  # another link draws differently
    push(c, f)
    assert delivered(c) != got


def test_draws_do_not_depend_on_what_else_was_offered():
    f = faults(FaultRule(loss=0.5), seed=3)
    full, part = FaultyLink("state", 1, 0), FaultyLink("state", 1, 0)
    push(full, f, 200)
    for seq in range(101, 201):  # joined late: same fate for the same seq
        part.offer(seq, seq, seq * 0.01, f)
    assert [s for s in delivered(full) if s > 100] == delivered(part)


def runs_of_losses(got, n):
    lost = np.ones(n + 1, bool)
    lost[0] = False
    lost[got] = False
    runs, cur = [], 0
    for x in lost[1:]:
        if x:
            cur += 1
        elif cur:
            runs.append(cur)
            cur = 0
    return runs


def test_gilbert_elliott_losses_come_in_bursts():
    n = 5000
    ge = FaultyLink("state", 1, 0)
    push(ge, faults(FaultRule(burst_enter=0.02, burst_leave=0.2, burst_loss=1.0)), n)
    iid = FaultyLink("state", 1, 0)
    got_ge = delivered(ge)
    rate = 1 - len(got_ge) / n
    push(iid, faults(FaultRule(loss=rate)), n)
    assert 0.04 < rate < 0.15  # stationary bad fraction 0.02 / 0.22 ~ 9 %
    assert np.mean(runs_of_losses(got_ge, n)) > 3 * np.mean(runs_of_losses(delivered(iid), n))


def test_delay_jitter_and_due_times():
    link = FaultyLink("state", 1, 0)
    f = faults(FaultRule(delay_ms=100, jitter_ms=20))
    link.offer("a", 1, 1.0, f)
    assert link.due(1.07) == []
    assert link.due(1.2) == ["a"]


def test_duplicates_and_outages():
    link = FaultyLink("state", 1, 0)
    push(link, faults(FaultRule(duplicate=1.0)), 10)
    assert delivered(link) == [s for s in range(1, 11) for _ in range(2)]
    out = FaultyLink("state", 1, 0)
    push(out, faults(FaultRule(outages=[(0.5, 1.0)])), 200)
    got = delivered(out)
    assert not [s for s in got if 0.5 <= s * 0.01 < 1.0] and len(got) == 150
    assert out.lost == 50


@pytest.mark.parametrize("src,dst,expect", [(1, 0, 2), (2, 0, 1), (1, 2, None)])
def test_last_matching_rule_wins(src, dst, expect):
    rules = [FaultRule(dst=0, loss=0.1), FaultRule(src=1, dst=0, loss=0.2)]
    r = matching_rule(rules, "state", src, dst)
    assert (None if r is None else {0.1: 1, 0.2: 2}[r.loss]) == expect


@pytest.mark.parametrize("rule, why", [
    (FaultRule(link="state", src=0, dst=2), None),
    (FaultRule(link="sensor", dst=1), None),
    (FaultRule(link="cmd", src=2), None),
    (FaultRule(link="state", dst=3), "receiving agent 3 is not in the fleet (agents 0..2)"),
    (FaultRule(link="state", src=5), "sending agent 5 is not in the fleet"),
    (FaultRule(link="sensor", src=1), "a sensor link runs simd -> agent"),
    (FaultRule(link="cmd", dst=1), "a command link runs agent -> simd"),
])
def test_a_rule_that_can_match_no_link_is_named(rule, why):
    got = rule_problem(rule, 3)
    assert got == why if why is None else why in got
    if why is not None:  # and indeed no link of the fleet matches it
        links = [("state", j, i) for j in range(3) for i in range(3) if i != j] + \
            [("sensor", None, i) for i in range(3)] + [("cmd", j, None) for j in range(3)]
        assert all(matching_rule([rule], *link) is None for link in links)


def test_a_link_set_gives_what_its_links_give_peer_by_peer_and_forgets_a_dropped_peer():
    """Each peer's messages come as its own FaultyLink would give them (the same seeded
    draws: the links are named after their true ends), peers in order; a link that emptied
    is not asked again until offered to; a dropped peer's held messages are gone."""
    f = Faults(seq=1, t=0.0, stamp=0, version=1, seed=3,
               rules=[FaultRule(link="state", delay_ms=20.0, jitter_ms=15.0, loss=0.3)])
    links = LinkSet("state", 0)
    plain = {j: FaultyLink("state", j, 0) for j in (1, 2, 5)}
    for seq in range(1, 60):
        for j in (5, 1, 2):  # offered out of peer order
            links.offer(j, (j, seq), seq, seq * 0.01, f)
            plain[j].offer((j, seq), seq, seq * 0.01, f)
        t = seq * 0.01
        assert links.due(t) == [m for j in sorted(plain) for m in plain[j].due(t)]
        assert links.holds(2) == plain[2].pending()
    assert links.lost() == {j: plain[j].lost for j in sorted(plain) if plain[j].lost}
    assert list(links.lost()) == sorted(links.lost())
    links.drop(1)
    rest = links.due(10.0)
    assert rest and all(j != 1 for j, _ in rest)
    assert not links.pending() and links.due(20.0) == []
    # sensor links run simd -> agent: the peer is the receiving end
    sent = LinkSet("sensor", None, peers_send=False)
    sent.offer(4, "x", 1, 0.0, None)
    assert (sent.links[4].src, sent.links[4].dst) == (None, 4)
