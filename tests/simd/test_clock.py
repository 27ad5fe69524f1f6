"""The lockstep clock with a fake wall clock: advance, stall (drop), readmission, pause and
restart, without processes or waits."""

from fleetform.simd.clock import LockstepClock, Verdict


def clock(n=3, timeout=3.0):
    c = LockstepClock(timeout=timeout)
    for i in range(n):
        c.alive(i, True)
    return c


def tick(c, now, answers, n=3, seq0=100):
    """Start a tick at ``now``, send every fed vehicle sensor seq0 + v, take ``answers``
    (vehicle -> sensor seq it answers); the poll verdict at ``now``."""
    fed = c.start_tick(range(n), now)
    for v in fed:
        c.sent(v, seq0 + v)
    for v, sseq in answers.items():
        c.answer(v, cmd_seq=sseq, sensor_seq=sseq)
    return fed, c.poll(now)


def test_advances_when_every_live_agent_answered():
    c = clock()
    fed, p = tick(c, 0.0, {0: 100, 1: 101})
    assert fed == [0, 1, 2] and p.verdict is Verdict.WAIT and p.waiting == {2}
    c.answer(2, cmd_seq=102, sensor_seq=102)
    assert c.poll(0.1).verdict is Verdict.ADVANCE
    assert c.end_tick() == {0: 100, 1: 101, 2: 102}


def test_an_answer_to_an_old_sensor_does_not_count():
    c = clock(n=1)
    tick(c, 0.0, {0: 99})  # answers the previous tick's sensor
    assert c.poll(0.0).verdict is Verdict.WAIT


def test_a_dead_agent_is_not_waited_for():
    c = clock()
    tick(c, 0.0, {0: 100, 1: 101})
    c.alive(2, False)
    assert c.poll(0.01).verdict is Verdict.ADVANCE


def test_silent_agent_dropped_at_the_deadline_then_fed_nothing_until_it_answers():
    c = clock(timeout=3.0)
    _, p = tick(c, 0.0, {0: 100, 1: 101})
    assert c.poll(2.9).verdict is Verdict.WAIT
    p = c.poll(3.0)
    assert p.verdict is Verdict.DROP and p.dropped == {2}
    c.end_tick()
    # the next ticks run without it: its vehicle is not fed (failsafe), nobody waits
    fed, p = tick(c, 3.1, {0: 100, 1: 101}, seq0=200)
    assert fed == [0, 1] and p.verdict is Verdict.WAIT
    c.answer(0, 200, 200)
    c.answer(1, 201, 201)
    assert c.poll(3.2).verdict is Verdict.ADVANCE
    c.end_tick()
    # it finally answers the last sensor it was sent (seq 102): readmitted, fed again
    fed, _ = tick(c, 4.0, {0: 300, 1: 301}, seq0=300)
    assert fed == [0, 1]
    assert c.answer(2, cmd_seq=7, sensor_seq=102) is True
    assert c.poll(4.0).verdict is Verdict.ADVANCE
    c.end_tick()
    fed, _ = tick(c, 4.1, {}, seq0=400)
    assert fed == [0, 1, 2]  # from the current tick, no backlog


def test_nobody_answering_pauses_instead_of_running_on():
    c = clock(timeout=1.0)
    tick(c, 0.0, {})
    p = c.poll(1.0)
    assert p.verdict is Verdict.PAUSE and c.paused and p.until == 2.0
    assert c.poll(1.5).verdict is Verdict.WAIT  # still waiting: no physics for nobody
    assert c.poll(2.0).verdict is Verdict.PAUSE
    c.answer(1, 101, 101)  # one comes back: the silent others are dropped at the deadline
    p = c.poll(3.0)
    assert p.verdict is Verdict.DROP and p.dropped == {0, 2}


def test_with_every_agent_stalled_the_clock_stands_until_one_answers_again():
    c = clock(n=2, timeout=1.0)
    tick(c, 0.0, {0: 100}, n=2)
    assert c.poll(1.0).dropped == {1}
    c.end_tick()
    fed, _ = tick(c, 1.1, {}, n=2, seq0=200)  # agent 0 stalls too
    assert fed == [0]
    assert c.poll(2.1).verdict is Verdict.PAUSE  # nobody answers: no physics for nobody
    assert c.poll(3.1).verdict is Verdict.PAUSE
    assert c.answer(1, cmd_seq=9, sensor_seq=101) is True  # 1 answers its last sensor
    assert c.poll(3.2).verdict is Verdict.WAIT  # still waiting for 0, until the deadline
    assert c.poll(4.1).dropped == {0}
    c.end_tick()
    fed, _ = tick(c, 4.2, {}, n=2, seq0=300)
    assert fed == [1]


def test_a_restarted_agent_is_fed_from_its_first_tick():
    c = clock(timeout=1.0)
    tick(c, 0.0, {0: 100, 1: 101})
    c.poll(1.0)  # agent 2 dropped
    c.end_tick()
    c.alive(2, False)
    c.alive(2, True)  # killed and restarted: its token appears again
    fed, _ = tick(c, 2.0, {})
    assert fed == [0, 1, 2]
