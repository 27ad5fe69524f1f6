"""tools/change.py: when an operator's change applies, and what it refuses to publish."""

import pytest

from fleetform.bus.messages import STATUS_PERIOD, Formation, Reference, SimStatus, Topology
from fleetform.tools.change import (
    APPLY_LEAD,
    apply_time,
    not_live_note,
    past_note,
    refuse_unsound,
)


def status(t: float, rtf: float, stamp_ns: int, clock: str = "lockstep") -> SimStatus:
    return SimStatus(seq=1, t=t, stamp=stamp_ns, clock=clock, tick=round(t * 100),
                     physics_hz=1000.0, control_hz=100.0, rtf=rtf, vehicles=[0, 1, 2])


def test_a_fast_fleet_is_given_the_lead_at_its_speed_from_where_it_is_now():
    """A lockstep fleet at 20x, its status 0.05 s of wall time old: it is one sim second
    past the status already, and flies two more during the lead."""
    now = 10**18
    t = apply_time(status(30.0, 20.0, now - 50_000_000), now)
    assert abs(t - (30.0 + 20.0 * (0.05 + APPLY_LEAD))) < 1e-9


def test_real_time_keeps_the_lead_of_a_tenth_of_a_second():
    now = 10**18
    assert abs(apply_time(status(5.0, 1.0, now, "realtime"), now) - (5.0 + APPLY_LEAD)) < 1e-9


def test_a_paused_or_slow_clock_still_gets_the_lead_in_sim_time():
    now = 10**18
    assert apply_time(status(8.0, 0.0, now), now) >= 8.0 + APPLY_LEAD
    assert apply_time(status(8.0, 0.3, now), now) >= 8.0 + APPLY_LEAD


def test_a_status_from_the_future_or_the_distant_past_is_not_extrapolated_beyond_its_period():
    """Clocks of two hosts may disagree: the age is taken between 0 and one status period."""
    now = 10**18
    assert apply_time(status(8.0, 20.0, now + 5 * 10**9), now) == 8.0 + 20.0 * APPLY_LEAD
    far = apply_time(status(8.0, 20.0, now - 60 * 10**9), now)
    assert abs(far - (8.0 + 20.0 * (STATUS_PERIOD + APPLY_LEAD))) < 1e-9


def test_an_at_already_past_is_told_and_one_ahead_is_not():
    now = 10**18
    note = past_note(12.0, status(30.0, 20.0, now))
    assert note is not None and "already past" in note and "t=30.00" in note
    assert past_note(31.0, status(30.0, 20.0, now)) is None
    assert past_note(12.0, None) is None  # no sim/status heard: nothing to compare with


def formation(altitude: float) -> Formation:
    return Formation(seq=0, t=1.0, stamp=0, version=3, name="hline",
                     offsets={0: (0.0, 0.0), 1: (1.0, 0.0)}, altitude=altitude, t_apply=1.0)


def test_a_sound_change_is_published_as_built():
    msgs = [formation(2.0), Topology(seq=0, t=1.0, stamp=0, version=4, name="ring", n=2,
                                     edges=[(0, 1), (1, 0)], pinned={0: 1.0}, t_apply=1.0)]
    assert refuse_unsound(msgs) is msgs


@pytest.mark.parametrize("msg, why", [
    # the decoder's bounds (docs/wire.md): an agent drops it, the change would time out
    (formation(-1.0), "formation: Expected `float` >= 0.0"),
    # decodes, but cannot be flown: not strongly connected
    (Topology(seq=0, t=1.0, stamp=0, version=4, name="x", n=3, edges=[(0, 1), (1, 2)],
              pinned={}, t_apply=1.0), "topology"),
    (Reference(seq=0, t=1.0, stamp=0, version=5, kind="circle", params={"speed": 3.0},
               t_apply=1.0), "reference"),
])
def test_a_change_the_agents_would_refuse_is_refused_before_it_is_published(msg, why):
    with pytest.raises(ValueError, match="the agents would refuse this") as exc:
        refuse_unsound([formation(1.0), msg])
    assert why in str(exc.value)


def test_agents_not_live_are_named_when_a_change_reached_fewer_than_the_fleet():
    assert not_live_note(6, set(range(6))) is None
    assert not_live_note(6, set()) is None  # none live: the report itself says so
    note = not_live_note(6, {0, 1, 2, 3})
    assert note.startswith("2 of the fleet's 6 agents were not live (4, 5)")
    assert "..." in not_live_note(100, {0})  # a long list is cut, not printed whole
