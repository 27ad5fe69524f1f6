"""The lockstep clock as a pure object: who was sent a sensor this tick, who answered, who is
alive, and whether the tick may end. No I/O and no clock of its own: the caller passes the
wall time in, so stall, readmission and pause are unit-tested with a fake clock.

Rules (docs/architecture.md, "Clocks"):

- tick k ends (ADVANCE) when every live agent that was sent a sensor this tick answered it;
- a live agent silent for ``timeout`` s of wall time is not waited for again (DROP): it is
  sent no sensor (its vehicle goes to failsafe) until it answers the last sensor it was sent,
  and from the next tick it is fed the vehicle's current state (READMIT, no backlog);
- when nobody answers at all within ``timeout`` the clock pauses (PAUSE) rather than fly
  physics for nobody, and goes on waiting;
- an agent whose liveliness token (re)appears is fed again from the next tick.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field


class Verdict(enum.Enum):
    ADVANCE = "advance"  # every awaited answer is in: end the tick
    WAIT = "wait"  # answers still awaited, deadline not reached
    PAUSE = "pause"  # nobody answered within the timeout: keep waiting, physics stands still
    DROP = "drop"  # some agents missed the deadline: stop waiting for them, end the tick


@dataclass(frozen=True)
class Poll:
    verdict: Verdict
    waiting: frozenset[int] = frozenset()  # live agents sent a sensor, not answered yet
    dropped: frozenset[int] = frozenset()  # DROP: agents no longer waited for
    until: float | None = None  # WAIT / PAUSE: wall time of the next deadline


ADVANCE = Poll(Verdict.ADVANCE)  # frozen, so one for every tick (a Poll costs about 1 us)


@dataclass
class LockstepClock:
    """One tick at a time: ``start_tick`` -> ``sent``* -> (``answer``* / ``poll``)* ->
    ``end_tick``."""

    timeout: float = 3.0  # s of wall time a live agent may stay silent
    live: set[int] = field(default_factory=set)
    unresponsive: set[int] = field(default_factory=set)  # missed a deadline, not readmitted
    last_sent: dict[int, int] = field(default_factory=dict)  # vehicle -> last sensor seq sent
    _joined: set[int] = field(default_factory=set)
    _expected: dict[int, int] = field(default_factory=dict)  # this tick: vehicle -> sensor seq
    _got: set[int] = field(default_factory=set)
    _answered: dict[int, int] = field(default_factory=dict)  # this tick: id -> last cmd seq
    _readmitted: set[int] = field(default_factory=set)
    _deadline: float = 0.0
    paused: bool = False

    # -- membership ---------------------------------------------------------------------
    def alive(self, agent: int, up: bool) -> None:
        if up:
            self.live.add(agent)
            self._joined.add(agent)
        else:
            self.live.discard(agent)

    # -- one tick -----------------------------------------------------------------------
    def start_tick(self, vehicles: range | list[int], now: float) -> list[int]:
        """Begin a tick; the vehicles whose agents are fed a sensor (not the stalled ones:
        once a stalled agent answers its last sensor it gets the vehicle's state as it is
        then, not a queue of old ticks it could never catch up with)."""
        self.unresponsive -= self._joined  # a (re)started agent is fed from its first tick
        self._joined = set()
        self._expected = {}
        self._got = set()
        self._readmitted = set()
        self._deadline = now + self.timeout
        self.paused = False
        return [v for v in vehicles if v not in self.unresponsive]

    def sent(self, vehicle: int, sensor_seq: int) -> None:
        """A sensor actually published this tick (after the sensor link's faults)."""
        self._expected[vehicle] = sensor_seq
        self.last_sent[vehicle] = sensor_seq

    def answer(self, agent: int, cmd_seq: int, sensor_seq: int) -> bool:
        """A command received (before its link's faults: a delayed command still answers).
        True when it readmits a stalled agent (fed again from the next tick)."""
        self._answered[agent] = max(self._answered.get(agent, 0), cmd_seq)
        if self._expected.get(agent) == sensor_seq:
            self._got.add(agent)
        elif agent in self.unresponsive and self.last_sent.get(agent) == sensor_seq:
            self.unresponsive.discard(agent)
            self._readmitted.add(agent)
            return True
        return False

    def poll(self, now: float) -> Poll:
        """May the tick end? See the module's rules."""
        awaited = (self.live & set(self._expected)) - self.unresponsive
        waiting = awaited - self._got
        # with nobody to wait for but stalled agents alive, wait for one of them to answer
        # again rather than run on for nobody
        if not waiting and (awaited or self._readmitted or not self.live & self.unresponsive):
            return ADVANCE
        if now < self._deadline:
            return Poll(Verdict.WAIT, frozenset(waiting), until=self._deadline)
        if not (self._got or self._readmitted):
            # nobody answers: the clock pauses rather than fly physics for nobody
            self.paused = True
            self._deadline = now + self.timeout
            return Poll(Verdict.PAUSE, frozenset(waiting), until=self._deadline)
        self.unresponsive |= waiting
        return Poll(Verdict.DROP, frozenset(waiting), dropped=frozenset(waiting))

    def end_tick(self) -> dict[int, int]:
        """Per agent heard this tick, the seq of its last command (sent to every agent with
        the next tick's sensor: its neighbours then wait for the state of that seq)."""
        out, self._answered = self._answered, {}
        return out
