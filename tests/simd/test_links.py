"""The link layer's fast paths (no fault on a kind of link, nothing delayed) give exactly what
the plain links give: the same messages, in the same order, at the same calls."""

from hypothesis import given, settings
from hypothesis import strategies as hs

from fleetform.agentd.neighbours import NeighbourTracker
from fleetform.bus.faults import FaultyLink
from fleetform.bus.messages import Command, FaultRule, Faults, Sensor, State
from fleetform.simd.physics import CommandLinks, SensorLinks

N = 3
DT = 0.01
# None, a rule for another kind of link, loss, a delay, a duplicate: the fast path is taken
# only for the first two
RULES = [None, FaultRule(link="state", loss=0.5), FaultRule(link="cmd", loss=0.4),
         FaultRule(link="cmd", delay_ms=25.0, jitter_ms=10.0), FaultRule(link="cmd", src=1,
         duplicate=0.5), FaultRule(link="sensor", delay_ms=15.0), FaultRule(link="sensor",
         loss=0.3), FaultRule(link="state", delay_ms=30.0)]


def faults(k: int) -> Faults | None:
    return None if RULES[k] is None else Faults(seq=1, t=0.0, stamp=0, version=1,
                                                rules=[RULES[k]], seed=5)


def ids(msgs) -> list[tuple[int, int]]:
    return [(m.id, m.seq) for m in msgs]


ticks = hs.lists(hs.tuples(hs.integers(0, len(RULES) - 1),  # faults in force
                           hs.sets(hs.integers(0, N - 1)),  # who sends this tick
                           hs.integers(1, 3)),  # times the receiver asks what is due
                 min_size=1, max_size=40)


@settings(max_examples=150, deadline=None)
@given(ticks)
def test_command_links_as_plain_links(plan):
    fast = CommandLinks(N)
    plain = [FaultyLink("cmd", v, None) for v in range(N)]
    seq = [0] * N
    for tick, (k, senders, asks) in enumerate(plan):
        t, f = tick * DT, faults(k)
        for v in sorted(senders):
            seq[v] += 1
            c = Command(seq=seq[v], t=t, stamp=0, id=v, sensor_seq=seq[v], tick=tick,
                        u=(0.0, 0.0, 0.0, 0.0))
            fast.offer(c, f)
            plain[v].offer(c, c.seq, c.t, f)
        for _ in range(asks):
            want = [c for link in plain for c in link.due(t)]
            assert ids(fast.due(t)) == ids(want)
    assert fast.lost() == {v: link.lost for v, link in enumerate(plain) if link.lost}


def test_a_command_from_ahead_of_the_clock_waits_as_in_a_plain_link():
    """A restarted simd's clock can be behind a command (computed for a later tick): it is
    held until then, whether it came by the shortcut or not."""
    links = CommandLinks(2)
    ahead = Command(seq=1, t=0.5, stamp=0, id=1, sensor_seq=1, tick=50, u=(1.0, 0, 0, 0))
    now = Command(seq=1, t=0.1, stamp=0, id=0, sensor_seq=1, tick=10, u=(2.0, 0, 0, 0))
    links.offer(ahead, None)
    links.offer(now, None)
    assert ids(links.due(0.1)) == [(0, 1)]
    assert ids(links.due(0.4)) == []
    assert ids(links.due(0.5)) == [(1, 1)]


@settings(max_examples=150, deadline=None)
@given(ticks)
def test_sensor_links_as_plain_links(plan):
    fast = SensorLinks()
    plain = [FaultyLink("sensor", None, v) for v in range(N)]
    for tick, (k, fed, _) in enumerate(plan):
        t, f = tick * DT, faults(k)
        sensors = [Sensor(seq=tick + 1, t=t, stamp=0, id=v, tick=tick, pos=(0, 0, 0),
                          vel=(0, 0, 0), acc=(0, 0, 0), att=(0, 0, 0), rate=(0, 0, 0))
                   for v in sorted(fed)]
        for s in sensors:
            plain[s.id].offer(s, s.seq, s.t, f)
        want = [s for link in plain for s in link.due(t)]
        assert ids(fast.send(sensors, f, t)) == ids(want)


class PlainTracker(NeighbourTracker):
    """Every state through its link (the tracker without its fast path)."""

    def __init__(self, agent_id, control_hz):
        super().__init__(agent_id, control_hz)
        self.plain: dict[int, FaultyLink] = {}

    def view(self, t, faults):
        keep = []
        for st in self.held:
            if st.t > t - self.dt + 1e-9:
                keep.append(st)
                continue
            link = self.plain.get(st.id)
            if link is None:
                link = self.plain[st.id] = FaultyLink("state", st.id, self.id)
            link.offer(st, st.seq, st.t, faults)
        self.held = keep
        for j, link in self.plain.items():
            for st in link.due(t - self.dt):
                cur = self.newest.get(j)
                if cur is None or st.tick > cur.tick or st.seq < cur.seq:
                    self.newest[j] = st
        return self.newest

    def lost(self):
        return {j: link.lost for j, link in self.plain.items() if link.lost}

    def _forget(self, j):
        super()._forget(j)
        self.plain.pop(j, None)


@settings(max_examples=150, deadline=None)
@given(ticks)
def test_neighbour_tracker_as_plain_links(plan):
    fast, plain = NeighbourTracker(0, 1 / DT), PlainTracker(0, 1 / DT)
    for tr in (fast, plain):
        for j in range(1, N + 1):
            tr.subscribed(j, 0.0)
            tr.alive(j, True)
    seq = [0] * (N + 1)
    for tick, (k, senders, asks) in enumerate(plan):
        t, f = tick * DT, faults(k)
        for j in sorted(senders):
            seq[j + 1] += 1
            st = State(seq=seq[j + 1], t=t, stamp=0, id=j + 1, tick=tick, pos=(0, 0, 1),
                       vel=(0, 0, 0), acc=(0, 0, 0), att=(0, 0, 0), topology_version=1,
                       formation_version=1)
            assert fast.receive(st) is None and plain.receive(st) is None
        for _ in range(asks):
            a, b = fast.view(t, f), plain.view(t, f)
            assert {j: (s.seq, s.tick) for j, s in a.items()} == \
                {j: (s.seq, s.tick) for j, s in b.items()}
    assert fast.lost() == plain.lost()
