"""A user's controller on the bus: one from a file outside the package flies the paper
scenario in lockstep (the same numbers as in-process), and a controller that fails leaves
its agent hovering and reported while the rest of the fleet keeps its formation."""

import shutil

import numpy as np
import pytest

from fleetform.bus.messages import State
from fleetform.scenarios import scenario as scenarios
from fleetform.tools.offline import fly
from fleetform.topology.formations import formation_error
from tests.conftest import Procs, free_port
from tests.integration.test_faults_lockstep import by_tick

pytestmark = pytest.mark.integration

EXAMPLE = scenarios.HERE.parent / "docs" / "examples" / "pd_consensus.py"

BROKEN = '''
from fleetform.control.controllers import BacksteppingConsensus

class BrokenOnTwo(BacksteppingConsensus):
    """The default controller, except that agent 2's raises from t = 8 s."""
    def step(self, s):
        if self.id == 2 and s.t >= 8.0:
            raise ZeroDivisionError("deliberately broken")
        return super().step(s)
'''


def scenario_with(tmp_path, controller):
    paper = (scenarios.HERE / "paper.toml").read_text()
    sc_file = tmp_path / "mine.toml"
    sc_file.write_text(paper.replace('name = "paper"', f'name = "mine"\ncontroller = '
                                                       f'"{controller}"', 1))
    return sc_file


def fly_up(tmp_path, sc_file, duration):
    out = tmp_path / "run.mcap"
    ps = Procs(tmp_path)
    try:
        p = ps.module("fleet", "tools.cli", "up", "--clock", "lockstep", "-q", "--duration",
                      str(duration), "--meeting", f"tcp/127.0.0.1:{free_port()}",
                      "--scenario", str(sc_file), "--record", str(out),
                      "--log-dir", str(tmp_path / "logs"))
        assert p.wait(300) == 0, ps.log("fleet")
    finally:
        ps.stop()
    return by_tick(out, "/state", State)


def test_a_user_controller_from_a_file_flies_the_paper_in_lockstep(tmp_path):
    shutil.copy(EXAMPLE, tmp_path / "my_pd.py")  # outside the package, found beside the toml
    sc_file = scenario_with(tmp_path, "my_pd.py:PDConsensus")
    states = fly_up(tmp_path, sc_file, 20)
    pos = np.array([[states[k][i].pos for i in range(3)] for k in sorted(states)])
    ref = fly(scenarios.load(str(sc_file)), duration=20.0)
    assert np.array_equal(pos, ref.pos)  # its law, bit for bit the in-process fleet's
    last = states[max(states)]
    assert all(st.mode == "flying" and st.controller_errors == 0 for st in last.values())
    assert ref.formation_error[ref.at(14.99)] < 0.02  # it forms the line (and the column)
    assert ref.formation_error[ref.at(19.99)] < 0.05


def test_a_broken_controller_leaves_its_agent_hovering_and_reported(tmp_path):
    (tmp_path / "broken.py").write_text(BROKEN)
    states = fly_up(tmp_path, scenario_with(tmp_path, "broken.py:BrokenOnTwo"), 14)
    ticks = sorted(states)
    assert ticks[-1] == 1399  # every agent flew to the end: the failure killed nobody
    before, after = states[790], states[ticks[-1]]
    assert before[2].mode == "flying" and before[2].controller_errors == 0
    assert after[2].mode == "fallback" and after[2].controller_errors == 600  # every tick
    assert after[0].mode == after[1].mode == "flying"
    assert after[0].controller_errors == after[1].controller_errors == 0
    pos = np.array([after[i].pos for i in range(3)])
    assert abs(pos[2, 2] - 1.0) < 0.01  # hovering level at the formation's altitude
    hline = np.array([after[i].target for i in range(3)])  # r + delta_i
    assert formation_error(pos[:, :2], hline) < 0.02  # and the fleet still in its line
    log = (tmp_path / "logs").glob("agent*.log")
    assert any("its controller failed" in f.read_text() and "ZeroDivisionError" in f.read_text()
               for f in log)
