"""agentd/pacing.py: when a realtime agentd sends a tick's states (a fake clock)."""

import pytest

from fleetform.agentd.pacing import BUSY_MAX, FIRST_PHASE, MARGIN, WINDOW, StatePacing

PERIOD = 0.01


def fed(pacing: StatePacing, ticks: range, offset: float = 5.0, late: dict | None = None
        ) -> float:
    """Sensors of ``ticks`` arriving ``offset`` s after their sim time (plus ``late[k]``
    for tick k); the arrival of the last."""
    arrived = 0.0
    for k in ticks:
        arrived = offset + k * PERIOD + (late or {}).get(k, 0.0)
        pacing.sensor(arrived, k * PERIOD, k)
    return arrived


def test_nothing_known_yet_means_now():
    assert StatePacing(PERIOD).start_at(3.0) == 3.0


def test_the_phase_ends_its_margin_before_the_next_sensor():
    p = StatePacing(PERIOD)
    last = fed(p, range(1, 11))
    # before any phase was timed, a first guess of its length
    assert p.start_at(last) == pytest.approx(last + PERIOD - FIRST_PHASE - MARGIN)
    for took in (0.0011, 0.0015, 0.0012):
        p.took(took)
    # the longest recent phase, so that a slow one still ends before the sensor
    assert p.start_at(last) == pytest.approx(last + PERIOD - 0.0015 - MARGIN)


def test_a_late_sensor_does_not_make_the_next_one_late():
    """simd paces ticks by an absolute schedule: after a sensor 3 ms late the next is due
    on time, so the plan keeps the earliest offset seen."""
    p = StatePacing(PERIOD)
    fed(p, range(1, 11))
    p.took(0.001)
    late = fed(p, range(11, 12), late={11: 0.003})
    on_time = 5.0 + 12 * PERIOD
    assert p.start_at(late) == pytest.approx(on_time - 0.001 - MARGIN)


def test_an_earlier_schedule_moves_the_plan_at_once_a_later_one_within_the_window():
    p = StatePacing(PERIOD)
    fed(p, range(1, 11), offset=5.0)
    p.took(0.001)
    last = fed(p, range(11, 12), offset=4.996)  # simd restarted 4 ms earlier
    assert p.start_at(last) == pytest.approx(4.996 + 12 * PERIOD - 0.001 - MARGIN)
    # a schedule 2 ms later: planned early (no harm) until the window forgets the old one
    last = fed(p, range(12, 12 + WINDOW - 1), offset=4.998)
    assert p.start_at(last) == pytest.approx(4.996 + (12 + WINDOW - 1) * PERIOD - 0.001
                                              - MARGIN)
    last = fed(p, range(12 + WINDOW - 1, 12 + WINDOW), offset=4.998)
    assert p.start_at(last) == pytest.approx(4.998 + (12 + WINDOW) * PERIOD - 0.001
                                              - MARGIN)


def test_the_period_is_simds_own():
    """An agentd told 100 Hz under a simd at 200 Hz plans by the sensors' sim time per
    tick, so it never sleeps through the next sensor; skipped ticks change nothing."""
    p = StatePacing(PERIOD)
    fast = PERIOD / 2
    for k in (1, 2, 4, 5):
        p.sensor(5.0 + k * fast, k * fast, k)
    p.took(0.001)
    assert p.period == pytest.approx(fast)
    assert p.start_at(5.0 + 5 * fast) == pytest.approx(5.0 + 6 * fast - 0.001 - MARGIN)


def test_never_in_the_past_nor_more_than_a_period_ahead():
    p = StatePacing(PERIOD)
    last = fed(p, range(1, 11))
    p.took(0.02)  # a phase longer than the period: send at once
    assert p.start_at(last) == last
    q = StatePacing(PERIOD)
    fed(q, range(1, 11))
    # a clock far behind the plan waits one period at most
    assert q.start_at(0.0) == pytest.approx(PERIOD)


def test_a_tick_busy_for_much_of_the_period_sends_at_once():
    """A host whose commands and states take more than BUSY_MAX of the period finds its CPU
    awake anyway: its states go as soon as its commands are out."""
    p = StatePacing(PERIOD)
    last = fed(p, range(1, 11))
    p.took(0.0012)
    quiet = last + BUSY_MAX * PERIOD - 0.0012 - 0.0001  # commands done 1.7 ms after arrival
    assert p.start_at(quiet) == pytest.approx(last + PERIOD - 0.0012 - MARGIN)
    busy = last + BUSY_MAX * PERIOD - 0.0012 + 0.0001
    assert p.start_at(busy) == busy
