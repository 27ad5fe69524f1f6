"""The configuration book: which configuration is in force at a sim time."""

from fleetform.bus.messages import Reference
from fleetform.scenarios.book import ConfigBook, active_at
from tests.agentd.test_core import topo


def test_book_applies_highest_version_due():
    b = ConfigBook()
    assert b.add(topo(1)) is None
    assert b.add(topo(4, t_apply=15.0)) is None
    assert b.active("topology", 14.99).version == 1
    assert b.active("topology", 15.0).version == 4
    assert b.add(topo(4, t_apply=15.0)) is None  # a republication: nothing new
    assert b.changes == 2


def test_book_refuses_a_known_version_with_other_content():
    """Versions never collide (make_version), so the same version with other content is a
    mistake or a forgery: refused, the first one kept."""
    b = ConfigBook()
    b.add(topo(4, t_apply=15.0))
    why = b.add(topo(4, t_apply=99.0))
    assert why and "already held with other content" in why
    assert b.active("topology", 15.0).t_apply == 15.0


def test_active_at_is_the_highest_version_due():
    msgs = [topo(1), topo(3, t_apply=5.0), topo(2, t_apply=1.0)]
    assert active_at(msgs, 0.5).version == 1
    assert active_at(msgs, 2.0).version == 2
    assert active_at(msgs, 5.0).version == 3
    assert active_at([topo(1, t_apply=1.0)], 0.5) is None


def test_book_rejects_bad_topology_and_keeps_previous():
    b = ConfigBook()
    b.add(topo(1))
    why = b.add(topo(2, edges=[(1, 0)], pinned={0: 1.0}))
    assert why and "no directed path" in why
    assert b.active("topology", 100).version == 1


def test_book_rejects_bad_reference():
    b = ConfigBook()
    why = b.add(Reference(seq=1, t=0, stamp=0, version=1, kind="circle",
                          params={"period": 0.0}))
    assert "period" in why


def test_wanted_neighbours_include_pending_switch():
    b = ConfigBook()
    b.add(topo(1))  # L1: 0 listens to 1
    b.add(topo(2, t_apply=15.0, edges=[(2, 0), (0, 1), (1, 2)]))  # L2: 0 listens to 2
    assert b.wanted_neighbours(0, 10.0) == {1, 2}  # subscribed early to 2
    assert b.wanted_neighbours(0, 16.0) == {2}


def test_active_is_remembered_but_never_stale():
    """The book remembers what is in force until the next t_apply or the next message."""
    b = ConfigBook()
    b.add(topo(1))
    b.add(topo(3, t_apply=15.0))
    for t in (0.0, 5.0, 14.99, 14.999999):
        assert b.active("topology", t).version == 1
    assert b.active("topology", 15.0).version == 3
    assert b.active("topology", 14.0).version == 1  # back in time too
    b.add(topo(4, t_apply=10.0))  # a new message: the memo is not trusted any more
    assert b.active("topology", 12.0).version == 4
    assert b.active("topology", 16.0).version == 4
    assert active_at(b.messages["topology"], 16.0).version == 4
