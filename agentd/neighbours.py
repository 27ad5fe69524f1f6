"""What one agent knows of its in-neighbours, without I/O: the protocol side of listening.

``NeighbourTracker`` takes the neighbour states a transport delivered (zenoh subscriptions,
or the in-process hand-over between agents of one host), checks them (sequence, a neighbour
known to be gone), passes them through the link-fault layer (bus/faults.py) and says which
state of each neighbour the controller may use at a tick. It also keeps what a lockstep
agent waits for: the state a live neighbour published during the previous tick. Times are
passed in (sim time for data, a monotonic wall time for subscription age), so the tracker
never reads a clock.

A state enters the link layer at the first tick after the one it was sent at (it could not
be used earlier anyway), never at the moment it happened to arrive: so what the link layer
counts (``lost``) is the same in every lockstep run, whatever the arrival order.
"""

from __future__ import annotations

from collections.abc import Mapping

from fleetform.bus.faults import LinkSet, faults_on
from fleetform.bus.messages import Faults, State

SUB_SETTLE = 0.25  # s for a new subscription to reach its publisher (wall time)


class NeighbourTracker:
    """Agent ``agent_id``'s view of its in-neighbours.

    A state sent at t with link delay D is usable from tick time t + D + one tick (data is at
    least a tick old, as in lockstep); the newest usable state of each neighbour is kept.
    """

    def __init__(self, agent_id: int, control_hz: float) -> None:
        self.id = agent_id
        self.dt = 1.0 / control_hz
        self.links = LinkSet("state", agent_id)
        self.newest: dict[int, State] = {}
        self.held: list[State] = []  # received, not yet offered to their link
        self.seq: dict[int, int] = {}  # last seq accepted per neighbour (before faults)
        self.heard: set[int] = set()  # neighbours heard since subscribed
        self.live: set[int] = set()  # neighbours whose liveliness token is up
        self.gone: set[int] = set()  # neighbours whose token disappeared
        self.since: dict[int, float] = {}  # when each neighbour was subscribed (wall time)

    # -- what the transport reports ----------------------------------------------------
    def receive(self, st: State) -> str | None:
        """A state of neighbour ``st.id`` as delivered; None if taken (or quietly dropped),
        else the one-line reason it was rejected."""
        j = st.id
        if j in self.gone:
            return None  # sent before it died, drained after: its data already left the sums
        last = self.seq.get(j, 0)
        if st.seq <= last:
            return f"seq {st.seq} after {last}"
        self.seq[j] = st.seq
        self.heard.add(j)
        self.held.append(st)
        return None

    def alive(self, j: int, up: bool) -> None:
        """Neighbour j's liveliness token appeared (a restart counts from seq 1) or went (its
        last data leaves the sums at once, not when it goes stale)."""
        if up:
            self.live.add(j)
            self.gone.discard(j)
            self.seq.pop(j, None)
        else:
            self.live.discard(j)
            self.gone.add(j)
            self._forget(j)

    def subscribed(self, j: int, now: float) -> None:
        self.since[j] = now

    def unsubscribed(self, j: int) -> None:
        self.since.pop(j, None)
        self._forget(j)

    def _forget(self, j: int) -> None:
        self.links.drop(j)
        self.newest.pop(j, None)
        self.heard.discard(j)
        self.held = [st for st in self.held if st.id != j]

    # -- what the agent asks -----------------------------------------------------------
    def missing(self, answered: Mapping[int, int], now: float) -> set[int]:
        """Lockstep: live neighbours subscribed to whose state of seq ``answered[j]`` (the one
        published before the command simd received from j last tick) has not arrived yet.
        One subscribed a moment ago may have published it before the subscription reached it:
        not waited for until heard."""
        out = set()
        # its own few subscriptions, not every agent that answered (a host asks this of
        # each of its agents at every poll of a lockstep tick)
        for j, since in self.since.items():
            seq = answered.get(j)
            if seq is None or j not in self.live:
                continue
            if j not in self.heard and now - since <= SUB_SETTLE:
                continue
            if self.seq.get(j, 0) < seq:
                out.add(j)
        return out

    def view(self, t: float, faults: Faults | None) -> dict[int, State]:
        """The newest state of each neighbour usable at tick time t: what was sent before
        this tick enters its link now, with the faults in force now; then what the links
        deliver by one tick ago."""
        links = self.links
        if self.held:
            keep = []
            clear = not faults_on(faults, "state")
            sent_by = t - self.dt + 1e-9
            for st in self.held:
                if st.t > sent_by:
                    keep.append(st)  # sent at this tick or later: from the next tick on
                    continue
                if clear and not links.holds(st.id):
                    # no fault on state links, none delayed on this one: the link would give
                    # it back at once (held states of one neighbour are in seq order)
                    self._take(st)
                else:
                    links.offer(st.id, st, st.seq, st.t, faults)
            self.held = keep
        if links.pending():  # else no link holds anything to ask for
            for st in links.due(t - self.dt):
                self._take(st)
        return self.newest

    def _take(self, st: State) -> None:
        cur = self.newest.get(st.id)
        if cur is None or st.tick > cur.tick or st.seq < cur.seq:  # newer, or restarted
            self.newest[st.id] = st

    def lost(self) -> dict[int, int]:
        """States lost on each incoming link so far (the link layer's count)."""
        return self.links.lost()
