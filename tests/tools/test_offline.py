"""The in-process fleet reproduces the no-fault row of docs/control-law.md section 6."""

import numpy as np
import pytest

from fleetform.scenarios import scenario as scenarios
from fleetform.tools.offline import fly


@pytest.fixture(scope="module")
def paper():
    return fly(scenarios.load("paper"))


def test_holds_below_1mm_within_5s_of_each_switch(paper):
    for t_switch, t_end in [(0.0, 15.0), (15.0, 25.0)]:
        # the first hold includes take-off from the ground (not in the reference sim)
        settle = 5.0 if t_switch else 6.0
        assert paper.max_error(t_switch + settle, t_end) < 1e-3


def test_circle_formation_and_leader_tracking(paper):
    k = paper.at(30.0)
    # reference: about 5 mm and 2 cm as printed; about 0.6 mm with a delay-aware policy
    assert paper.formation_error[k:].max() < 0.002  # measured here: below 0.01 mm
    assert paper.leader_error[k:].max() < 0.01  # measured here: 0.01 mm


def test_everyone_flies_at_the_scenario_altitude(paper):
    assert np.allclose(paper.pos[paper.at(10.0):, :, 2], 1.0, atol=2e-3)
    assert all(m == "flying" for m in paper.modes[-1])


def test_deterministic():
    sc = scenarios.load("paper")
    a, b = fly(sc, duration=3.0), fly(sc, duration=3.0)
    assert np.array_equal(a.pos, b.pos)


def test_the_law_as_printed_reproduces_the_reference_row():
    """Gains.as_printed(): the paper's law with its typos corrected and nothing else: the
    reference figures of docs/control-law.md section 6 (circle about 5 mm, leader 2 cm)."""
    from fleetform.control.backstepping import Gains
    tr = fly(scenarios.load("paper"), gains=Gains.as_printed())
    k = tr.at(30.0)
    assert 0.003 < tr.formation_error[k:].max() < 0.007  # measured: 5.1 mm
    assert 0.012 < tr.leader_error[k:].max() < 0.025  # measured: 1.9 cm
    assert tr.max_error(6.0, 15.0) < 1e-3 and tr.max_error(20.0, 25.0) < 1e-3
