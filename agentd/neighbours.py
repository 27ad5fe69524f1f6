"""What one agent knows of its in-neighbours, without I/O: the protocol side of listening.

``NeighbourTracker`` takes the neighbour states a transport delivered (zenoh subscriptions,
or the in-process fleet's hand-over), checks them (id, sequence, a neighbour known to be
gone), passes them through the link-fault layer (bus/faults.py) and says which state of each
neighbour the controller may use at a tick. It also keeps what a lockstep agent waits for:
the state a live neighbour published during the previous tick. Times are passed in (sim time
for data, a monotonic wall time for subscription age), so the tracker never reads a clock.
"""

from __future__ import annotations

from collections.abc import Mapping

from fleetform.bus.faults import FaultyLink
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
        self.links: dict[int, FaultyLink] = {}
        self.newest: dict[int, State] = {}
        self.seq: dict[int, int] = {}  # last seq accepted per neighbour (before faults)
        self.heard: set[int] = set()  # neighbours heard since subscribed
        self.live: set[int] = set()  # neighbours whose liveliness token is up
        self.gone: set[int] = set()  # neighbours whose token disappeared
        self.since: dict[int, float] = {}  # when each neighbour was subscribed (wall time)

    # -- what the transport reports ----------------------------------------------------
    def offer(self, st: State, faults: Faults | None) -> str | None:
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
        link = self.links.get(j)
        if link is None:
            link = self.links[j] = FaultyLink("state", j, self.id)
        link.offer(st, st.seq, st.t, faults)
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
        self.links.pop(j, None)
        self.newest.pop(j, None)
        self.heard.discard(j)

    # -- what the agent asks -----------------------------------------------------------
    def missing(self, answered: Mapping[int, int], now: float) -> set[int]:
        """Lockstep: live neighbours subscribed to whose state of seq ``answered[j]`` (the one
        published before the command simd received from j last tick) has not arrived yet.
        One subscribed a moment ago may have published it before the subscription reached it:
        not waited for until heard."""
        out = set()
        for j, seq in answered.items():
            if j not in self.since or j not in self.live:
                continue
            if j not in self.heard and now - self.since[j] <= SUB_SETTLE:
                continue
            if self.seq.get(j, 0) < seq:
                out.add(j)
        return out

    def view(self, t: float) -> dict[int, State]:
        """The newest state of each neighbour usable at tick time t (after the link layer)."""
        for j, link in self.links.items():
            for st in link.due(t - self.dt):
                cur = self.newest.get(j)
                if cur is None or st.tick > cur.tick or st.seq < cur.seq:  # newer, or restarted
                    self.newest[j] = st
        return self.newest

    def lost(self) -> dict[int, int]:
        """States lost on each incoming link so far (the link layer's count)."""
        return {j: link.lost for j, link in self.links.items() if link.lost}
