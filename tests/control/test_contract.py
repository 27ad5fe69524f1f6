"""The controller contract: loading a user's controller, one-line errors, the fallback hover,
and the failing controller that leaves its agent hovering and reported."""

import math

import pytest

from fleetform.agentd.core import AgentCore
from fleetform.control.contract import ControllerError, Decision, hover, load_controller
from fleetform.control.controllers import BacksteppingConsensus, TanhConsensus
from fleetform.control.vehicle import VehicleParams
from tests.agentd.test_core import form, sensor, state_of, topo


class Raising:
    def __init__(self, agent_id, params, control_hz, options):
        self.calls = 0

    def step(self, s):
        self.calls += 1
        raise RuntimeError("boom")


class NonFinite(Raising):
    def step(self, s):
        return Decision(u=(math.nan, 0.0, 0.0, 0.0))


class Records(Raising):
    def step(self, s):
        self.last = s
        return Decision(u=(1.0, 0.0, 0.0, 0.0), acc_d=(0.5, -0.5))


def flying(agent, cls, options=None):
    a = AgentCore(agent, controller=cls, options=options)
    a.book.add(topo(1))
    a.book.add(form(2))
    return a


def test_loads_a_module_class_and_a_file_class(tmp_path):
    assert load_controller("fleetform.control.controllers:TanhConsensus") is TanhConsensus
    f = tmp_path / "mine.py"
    f.write_text("class Mine:\n    def __init__(self, *a): pass\n    def step(self, s): pass\n")
    assert load_controller(f"{f}:Mine").__name__ == "Mine"


@pytest.mark.parametrize("spec, words", [
    ("nocolon", "MODULE:CLASS"),
    ("fleetform.control.controllers:", "MODULE:CLASS"),
    ("/nowhere/x.py:C", "not found"),
    ("fleetform.nosuchmodule:C", "cannot load controller module"),
    ("fleetform.control.controllers:Missing", "no controller class 'Missing'"),
    ("fleetform.control.vehicle:VehicleParams", "no controller class"),  # no step()
])
def test_bad_specs_are_one_line_errors(spec, words):
    with pytest.raises(ControllerError) as e:
        load_controller(spec)
    assert words in str(e.value) and "\n" not in str(e.value)


def test_a_module_that_fails_to_import_is_one_line(tmp_path):
    f = tmp_path / "broken.py"
    f.write_text("import math\nraise ImportError('needs a thing\\nsecond line')\n")
    with pytest.raises(ControllerError, match="ImportError: needs a thing$"):
        load_controller(f"{f}:C")


def test_hover_holds_the_weight_level():
    p = VehicleParams()
    u = hover(sensor(pos=(0.3, 0.2, 1.0)), p, altitude=1.0)
    assert u[0] == pytest.approx(p.m * p.g) and u[1:] == (0.0, 0.0, 0.0)
    assert hover(sensor(pos=(0.0, 0.0, 0.8)), p, altitude=1.0)[0] > p.m * p.g  # climbs back


@pytest.mark.parametrize("cls", [Raising, NonFinite])
def test_a_failing_controller_falls_back_to_hover_and_is_counted(cls):
    a = flying(1, cls)
    for k in range(3):
        cmd, st = a.step(sensor(t=1.0 + k / 100, agent=1), {})
    assert st.mode == "fallback" and st.controller_errors == 3
    assert cmd.u == hover(sensor(agent=1), a.params, 1.0)
    assert a.info.error  # the reason, for the daemon's log


def test_the_controller_gets_the_situation_and_its_decision_is_used():
    a = flying(0, Records)
    nb = state_of(1, 0.99, (1.0, 0.0, 1.0))
    cmd, st = a.step(sensor(), {1: nb, 2: state_of(2, 0.2, (2.0, 0.0, 1.0))})
    s = a.controller.last
    assert s.agent == 0 and s.t == 1.0 and s.altitude == 1.0 and s.offset == (0.0, 0.0)
    assert s.in_neighbours == [1]  # edge 1 -> 0 only
    assert set(s.neighbours) == {1} and s.neighbours[1].age == pytest.approx(0.01)
    assert s.neighbours[1].offset == (1.0, 0.0) and s.neighbours[1].state is nb
    assert cmd.u == (1.0, 0.0, 0.0, 0.0) and st.acc_d == (0.5, -0.5)
    assert st.mode == "flying" and st.controller_errors == 0


def test_the_default_controller_is_backstepping_with_the_gains_as_options():
    a = AgentCore(0, options={"pos_a1": 2.0})
    assert isinstance(a.controller, BacksteppingConsensus) and a.gains.pos_a1 == 2.0
