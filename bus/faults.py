"""Link faults: loss, Gilbert-Elliott burst loss, delay, jitter, duplication and outage
windows on a directed link, applied where a message is received.

Every random draw is a function of (seed, link, message seq) alone, so a lockstep run with
faults is reproducible message for message, whatever the arrival order of other traffic.
Times are sim time: a message sent at t with delay D becomes usable at t + D (the receiver
uses data at least one control tick old, as without faults).
"""

from __future__ import annotations

import heapq
import random
from collections.abc import Iterable

from fleetform.bus.messages import FaultRule, Faults


def matching_rule(rules: Iterable[FaultRule], kind: str, src: int | None, dst: int | None
                  ) -> FaultRule | None:
    """The last rule that matches the link (later rules override earlier ones)."""
    found = None
    for r in rules:
        if r.link == kind and (r.src is None or r.src == src) and \
                (r.dst is None or r.dst == dst):
            found = r
    return found


def rule_problem(rule: FaultRule, n: int) -> str | None:
    """Why ``rule`` can match no link of a fleet of ``n`` agents (None if it can): an id
    outside 0..n-1, or an end the link kind does not have (a sensor link runs simd -> agent,
    so it has no sending agent; a command link runs agent -> simd). Such a rule is valid on
    the wire and does nothing, which is never what its author meant."""
    if rule.link == "sensor" and rule.src is not None:
        return "a sensor link runs simd -> agent: it has no sending agent (src, --from)"
    if rule.link == "cmd" and rule.dst is not None:
        return "a command link runs agent -> simd: it has no receiving agent (dst, --to)"
    for end, who in (("sending", rule.src), ("receiving", rule.dst)):
        if who is not None and not 0 <= who < n:
            return f"{end} agent {who} is not in the fleet (agents 0..{n - 1})"
    return None


def faults_on(faults: Faults | None, kind: str) -> bool:
    """Whether a rule of ``faults`` is for links of ``kind``. Without one every such link
    passes its messages on as sent, with no draw: what ``FaultyLink`` would do, which the hot
    paths then skip (its heap costs more than the step it feeds)."""
    return faults is not None and any(r.link == kind for r in faults.rules)


class FaultyLink:
    """One directed link: messages go in with their seq and send time, come out when due."""

    def __init__(self, kind: str, src: int | None, dst: int | None) -> None:
        self.kind, self.src, self.dst = kind, src, dst
        self._queue: list[tuple[float, int, object]] = []  # (due, order, item): a heap
        self._order = 0
        self._ge_seq = 0  # Gilbert-Elliott chain: evaluated up to this seq
        self._bad = False
        self.lost = 0
        self.duplicated = 0

    def _draws(self, seed: int, seq: int) -> random.Random:
        return random.Random(f"{seed}/{self.kind}/{self.src}/{self.dst}/{seq}")

    def _burst_bad(self, rule: FaultRule, seed: int, seq: int) -> bool:
        if rule.burst_enter <= 0.0:
            return False
        if seq <= self._ge_seq:  # out of order or duplicate: no new transition
            return self._bad
        for q in range(max(self._ge_seq + 1, seq - 10_000), seq + 1):
            u = random.Random(f"{seed}/{self.kind}/{self.src}/{self.dst}/{q}/ge").random()
            self._bad = (u >= rule.burst_leave) if self._bad else (u < rule.burst_enter)
        self._ge_seq = seq
        return self._bad

    def offer(self, item: object, seq: int, t_sent: float, faults: Faults | None) -> None:
        rule = matching_rule(faults.rules, self.kind, self.src, self.dst) if faults else None
        if rule is None:  # no fault on this link: due when sent, no draws
            self._push(t_sent, item)
            return
        seed = faults.seed
        rng = self._draws(seed, seq)
        u_loss, u_jit, u_dup = rng.random(), rng.random(), rng.random()
        if any(a <= t_sent < b for a, b in rule.outages):
            self.lost += 1
            return
        p_loss = rule.burst_loss if self._burst_bad(rule, seed, seq) else rule.loss
        if u_loss < p_loss:
            self.lost += 1
            return
        delay = rule.delay_ms + (2.0 * u_jit - 1.0) * rule.jitter_ms
        due = t_sent + max(delay, 0.0) / 1e3
        self._push(due, item)
        if u_dup < rule.duplicate:
            self.duplicated += 1
            self._push(due, item)

    def _push(self, due: float, item: object) -> None:
        self._order += 1
        heapq.heappush(self._queue, (due, self._order, item))

    def due(self, t: float) -> list:
        """Messages usable at sim time t, in the order they became due."""
        q = self._queue
        if not q or q[0][0] > t + 1e-9:
            return []
        out = []
        while q and q[0][0] <= t + 1e-9:
            out.append(heapq.heappop(q)[2])
        return out

    def pending(self) -> bool:
        """Whether messages wait in the link (offered, not yet due)."""
        return bool(self._queue)

    def clear(self) -> None:
        self._queue.clear()


class LinkSet:
    """A receiver's incoming links of one kind, one per peer, made when first offered to.
    Only links offered to since they last emptied are asked what is due: a receiver asks
    several times a tick, and asking every link each time cost more than the step it fed."""

    def __init__(self, kind: str, me: int | None, peers_send: bool = True) -> None:
        # links peer -> me (states, commands) or, with peers_send False, me -> peer (simd's
        # sensors: it applies the faults of links it sends on); me None is simd
        self.kind, self.me, self.peers_send = kind, me, peers_send
        self.links: dict[int, FaultyLink] = {}
        self._busy: set[int] = set()

    def _link(self, peer: int) -> FaultyLink:
        link = self.links.get(peer)
        if link is None:
            ends = (peer, self.me) if self.peers_send else (self.me, peer)
            link = self.links[peer] = FaultyLink(self.kind, *ends)
        return link

    def offer(self, peer: int, item: object, seq: int, t_sent: float,
              faults: Faults | None) -> None:
        self._link(peer).offer(item, seq, t_sent, faults)
        self._busy.add(peer)

    def holds(self, peer: int) -> bool:
        """Whether ``peer``'s link holds a message (offered, not yet due)."""
        # a link holding something was offered to since it last emptied: the set answers
        # the common case (nothing held) without a call
        return peer in self._busy and self.links[peer].pending()

    def pending(self) -> bool:
        """Whether some link may hold a message."""
        return bool(self._busy)

    def due(self, t: float) -> list:
        """Every message usable at sim time t, peer by peer (in peer order), each link's in
        the order they became due."""
        out: list = []
        idle = []
        for peer in sorted(self._busy):
            link = self.links[peer]
            out.extend(link.due(t))
            if not link.pending():
                idle.append(peer)
        self._busy.difference_update(idle)
        return out

    def drop(self, peer: int) -> None:
        """Forget ``peer``'s link and what it holds."""
        self.links.pop(peer, None)
        self._busy.discard(peer)

    def lost(self) -> dict[int, int]:
        """Messages lost so far on each link that lost any, in peer order."""
        return {p: self.links[p].lost for p in sorted(self.links) if self.links[p].lost}
