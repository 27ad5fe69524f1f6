"""The neighbour tracker: what a transport delivered, checked and through the link layer;
what a lockstep agent waits for; death and restart of a neighbour."""

from fleetform.agentd.neighbours import SUB_SETTLE, NeighbourTracker
from fleetform.bus.messages import FaultRule, Faults, State


def st(j, seq, tick):
    return State(seq=seq, t=tick / 100, stamp=0, id=j, tick=tick, pos=(0, 0, 1), vel=(0, 0, 0),
                 acc=(0, 0, 0), att=(0, 0, 0), topology_version=1, formation_version=2)


def tracker():
    tr = NeighbourTracker(0, 100.0)
    tr.subscribed(1, now=0.0)
    tr.alive(1, True)
    return tr


def test_usable_one_tick_later_and_newest_kept():
    tr = tracker()
    assert tr.receive(st(1, 1, 10)) is None
    assert tr.view(0.10, None) == {}  # sent at t = 0.10: usable from the next tick
    assert tr.view(0.11, None)[1].tick == 10
    tr.receive(st(1, 2, 11))
    assert tr.view(0.12, None)[1].tick == 11


def test_out_of_order_and_duplicate_rejected():
    tr = tracker()
    tr.receive(st(1, 5, 10))
    assert "seq 5 after 5" in tr.receive(st(1, 5, 10))
    assert "seq 4 after 5" in tr.receive(st(1, 4, 9))


def test_gone_neighbour_leaves_at_once_and_a_restart_counts_from_one():
    tr = tracker()
    tr.receive(st(1, 50, 10))
    tr.alive(1, False)
    assert tr.view(1.0, None) == {}
    assert tr.receive(st(1, 51, 11)) is None and tr.view(1.0, None) == {}  # drained after death
    tr.alive(1, True)
    assert tr.receive(st(1, 1, 300)) is None  # restarted: seq 1 again
    assert tr.view(3.01, None)[1].seq == 1


def test_lockstep_waits_for_the_answered_state_of_live_heard_neighbours():
    tr = tracker()
    tr.subscribed(2, now=0.0)
    tr.alive(2, True)
    tr.receive(st(1, 7, 10))
    # simd says agent 1 answered up to seq 8 and agent 2 up to 3: both are awaited
    # (2 was subscribed long enough ago, so it would have been heard)
    assert tr.missing({1: 8, 2: 3}, now=1.0) == {1, 2}
    tr.receive(st(1, 8, 11))
    assert tr.missing({1: 8, 2: 3}, now=1.0) == {2}
    tr.alive(2, False)  # a dead neighbour is not waited for
    assert tr.missing({1: 8, 2: 3}, now=1.0) == set()


def test_a_neighbour_subscribed_a_moment_ago_is_not_awaited_until_heard():
    tr = tracker()
    tr.subscribed(3, now=10.0)
    tr.alive(3, True)
    assert tr.missing({3: 4}, now=10.0 + SUB_SETTLE / 2) == set()
    assert tr.missing({3: 4}, now=10.0 + 2 * SUB_SETTLE) == {3}


def test_link_faults_apply_with_seeded_draws_whatever_the_arrival_order():
    """Two agents receive the same states at different moments (one gets each state a tick
    early): the link layer loses the same ones, and ``lost`` agrees tick by tick."""
    rule = FaultRule(loss=0.5)
    faults = Faults(seq=1, t=0, stamp=0, version=1, rules=[rule], seed=3)
    a, b = tracker(), tracker()
    for k in range(1, 201):
        a.receive(st(1, k, k))  # arrives during tick k
        if k > 1:
            b.receive(st(1, k - 1, k - 1))  # arrives a tick late
        va, vb = a.view((k + 0.5) / 100, faults), b.view((k + 0.5) / 100, faults)
        if k > 1:
            assert a.lost() == b.lost() and va.keys() == vb.keys()
    assert 60 < a.lost()[1] < 140


def test_a_delayed_state_comes_due_after_its_delay_and_the_link_empties_again():
    faults = Faults(seq=1, t=0.0, stamp=0, version=1, rules=[FaultRule(delay_ms=30.0)])
    tr = tracker()
    tr.receive(st(1, 1, 100))  # sent at t = 1.00, 30 ms on its link
    assert tr.view(1.01, faults) == {} and tr.view(1.03, faults) == {}
    assert tr.view(1.04, faults)[1].seq == 1  # due at 1.03: usable one tick later
    tr.receive(st(1, 2, 104))
    assert tr.view(1.05, faults)[1].seq == 1  # 2 waits in the link until 1.07
    assert tr.view(1.08, None)[1].seq == 2  # the faults ended: it still comes out
    tr.receive(st(1, 3, 108))
    assert tr.view(1.09, None)[1].seq == 3  # the link is empty again: passed on at once
