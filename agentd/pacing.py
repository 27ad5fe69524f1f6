"""When a realtime agentd sends a tick's states: shortly before its next sensor is due.

A realtime tick has two halves. The commands close the vehicles' loops and leave at once.
The states (and views, and the hand-overs to hosted neighbours) are used by the neighbours
only at the next tick. Sent right after the commands, they left the CPU idle for the rest
of the 10 ms period; on a virtual machine an idle CPU halts, and one that halted for most
of a tick runs slowly for a while after it wakes (docs/architecture.md, "Threads"), which is
when the next sensor arrives. Sent just before the next sensor is due, the same work keeps
the CPU awake for it. A neighbour gets the state before its own next tick either way, so
it uses the same tick's state.

Only a tick that leaves its CPU idle most of the period is paced: a host busy for a good
part of it (50 agents at N = 100) finds its CPU awake anyway, and there the states sent
late only crowded the start of the next tick (measured: docs/architecture.md, "Threads").

``StatePacing`` is pure: the daemon hands it the times (``time.perf_counter``) at which
sensors arrived and the state phase took, and asks it when to start the next one.
"""

from __future__ import annotations

from collections import deque

MARGIN = 0.0003  # s: the state phase is planned to end this long before the next sensor
WINDOW = 64  # ticks of arrivals and phase lengths kept (0.64 s at 100 Hz)
FIRST_PHASE = 0.002  # s: what a phase is assumed to take before one was timed
BUSY_MAX = 0.2  # share of the period a tick may be busy (sensor to states sent) and paced


class StatePacing:
    """Plans a realtime agentd's state phase from the sensors' arrivals.

    The next sensor is expected at the earliest offset seen (arrival minus the sensor's sim
    time) over the last WINDOW sensors, plus the next tick's sim time: simd paces ticks by
    an absolute schedule, so a late sensor does not make the next one late, while a sensor
    earlier than expected (simd restarted on another schedule) moves the plan at once. The
    period is simd's own (sim time per tick between two sensors), not a setting that might
    differ from it. The phase starts its longest recent length plus MARGIN before then,
    unless the tick so far (from its sensor's arrival) and that phase take more than
    BUSY_MAX of the period: then at once."""

    def __init__(self, period: float, margin: float = MARGIN, window: int = WINDOW,
                 busy_max: float = BUSY_MAX) -> None:
        self.period = period  # until two sensors tell simd's
        self.margin = margin
        self.busy_max = busy_max
        self._offsets: deque[float] = deque(maxlen=window)
        self._phases: deque[float] = deque(maxlen=window)
        self._last: tuple[float, int] | None = None  # (sim time, tick) of the last sensor
        self._arrived = 0.0  # when the last sensor arrived

    def sensor(self, arrived: float, t: float, tick: int) -> None:
        """A sensor of sim time ``t`` (its tick ``tick``) arrived at ``arrived``."""
        last = self._last
        if last is not None and tick > last[1] and t > last[0]:
            self.period = (t - last[0]) / (tick - last[1])
        self._last = (t, tick)
        self._arrived = arrived
        self._offsets.append(arrived - t)

    def took(self, seconds: float) -> None:
        """The state phase just sent took ``seconds``."""
        self._phases.append(seconds)

    def start_at(self, now: float) -> float:
        """When to start the state phase of the last sensor's tick (``now`` or later, at
        most one period from now)."""
        if self._last is None:
            return now
        phase = max(self._phases) if self._phases else FIRST_PHASE
        if now - self._arrived + phase > self.busy_max * self.period:
            return now  # its CPU is awake anyway
        due = min(self._offsets) + self._last[0] + self.period
        return min(max(due - phase - self.margin, now), now + self.period)
