"""The fault rows of docs/control-law.md section 6 and the latency-compensation comparison of its
section 7, in lockstep semantics (the in-process fleet; tests/integration checks that a
lockstep run over Zenoh gives the same numbers with faults on)."""

import pytest

from fleetform.bus.messages import FaultRule, Faults
from fleetform.control.backstepping import Gains
from fleetform.scenarios import scenario as scenarios
from fleetform.tools.offline import fly

NAIVE = Gains.as_printed()  # eq. 38 with data as received


def run(rule, gains=None):
    f = Faults(seq=1, t=0, stamp=0, version=100, rules=[rule], seed=1, t_apply=0.0)
    return fly(scenarios.load("paper"), gains=gains, extra=[f])


def holds(tr):
    return max(tr.formation_error[tr.at(14.99)], tr.formation_error[tr.at(24.99)])


def circle(tr):
    return tr.formation_error[tr.at(30.0):].max()


@pytest.fixture(scope="module")
def delay100():
    return run(FaultRule(delay_ms=100)), run(FaultRule(delay_ms=100), NAIVE)


def test_half_the_messages_lost():
    tr = run(FaultRule(loss=0.5))
    assert holds(tr) < 1e-3  # reference: < 1 mm
    assert circle(tr) < 0.015  # reference: about 1 cm (measured here: 0.001 cm)


def test_50ms_delay():
    tr = run(FaultRule(delay_ms=50))
    assert holds(tr) < 0.015  # reference: about 1.5 cm
    assert circle(tr) < 0.035  # reference: about 3.5 cm (measured here: 0.02 cm)


def test_100ms_delay_and_30_percent_loss():
    tr = run(FaultRule(delay_ms=100, loss=0.3))
    assert holds(tr) < 0.05  # reference: 3-5 cm (measured here: below 0.01 cm)
    assert circle(tr) < 0.085  # reference: about 8 cm


def test_two_second_outage_of_every_link_recovers():
    tr = run(FaultRule(outages=[(8.0, 10.0)]))
    assert tr.formation_error[tr.at(14.99)] < 1e-3  # recovered below 1 mm
    assert any(m == "holding" for row in tr.modes[tr.at(9.0):tr.at(10.0)] for m in row)


def test_latency_compensation_under_100ms_delay(delay100):
    on, off = delay100
    assert holds(off) > 0.005  # naive: the holds do not settle
    assert holds(on) * 3 <= holds(off)  # the goal: at least 3x smaller (measured: > 1000x)
    assert circle(on) <= circle(off)
