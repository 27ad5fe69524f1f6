"""What the paper's uniform alpha_i = 5 does (docs/control-law.md section 2), kept as documentation:
without the desired-angle rate one vehicle diverges from a 0.3 m offset; with it one
vehicle converges but three limit-cycle; the shipped defaults converge below 1 mm."""

import numpy as np

from fleetform.agentd.core import AgentCore
from fleetform.bus.messages import Formation, Reference, Topology
from fleetform.control.backstepping import Gains
from fleetform.control.vehicle import Z
from fleetform.scenarios import scenario as scenarios
from fleetform.simd.physics import Physics
from fleetform.tools.offline import fly

UNIFORM_5 = dict(alt_a1=5.0, alt_a2=5.0, att_a1=5.0, att_a2=5.0, yaw_a1=5.0, yaw_a2=5.0,
                 pos_a1=5.0, pos_a2=5.0)
PAPER = Gains.as_printed(**UNIFORM_5, rate_feedforward=False)
PAPER_WITH_RATE = Gains.as_printed(**UNIFORM_5, rate_feedforward=True)


def fly_single(gains: Gains, offset: float = 0.3, seconds: float = 20.0) -> np.ndarray:
    """One hovering vehicle asked to move ``offset`` m: position error per tick."""
    phys = Physics([(0.0, 0.0)])
    phys.states[:, Z] = 1.0
    phys.landed[:] = False
    agent = AgentCore(0, gains)
    agent.book.add(Topology(seq=1, t=0, stamp=0, version=1, name="solo", n=1, edges=[],
                            pinned={0: 1.0}))
    agent.book.add(Formation(seq=1, t=0, stamp=0, version=2, name="point",
                             offsets={0: (0.0, 0.0)}, altitude=1.0))
    agent.book.add(Reference(seq=1, t=0, stamp=0, version=3, kind="hold",
                             params={"x": offset, "y": 0.0}))
    err = []
    for _ in range(int(seconds * 100)):
        cmd, _ = agent.step(phys.sensor(0), {})
        phys.apply(cmd)
        phys.advance()
        err.append(np.linalg.norm(phys.states[0, :2] - (offset, 0.0)))
    return np.array(err)


def test_paper_gains_without_rate_feedforward_diverge():
    err = fly_single(PAPER)
    assert err[-1] > 1.0  # ends metres away from a target 0.3 m off: diverged


def test_paper_gains_with_rate_feedforward_fly_one_vehicle():
    assert fly_single(PAPER_WITH_RATE)[-200:].max() < 1e-3


def test_default_gains_fly_one_vehicle():
    assert fly_single(Gains())[-200:].max() < 1e-3


def test_paper_gains_with_rate_limit_cycle_a_fleet():
    tr = fly(scenarios.load("paper"), gains=PAPER_WITH_RATE, duration=15.0)
    # never settles: centimetres of formation error all through the last 5 s of the hold
    assert tr.formation_error[tr.at(10.0):].min() > 0.01
