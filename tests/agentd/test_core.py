import numpy as np

from fleetform.agentd.core import AgentCore
from fleetform.bus.messages import Formation, Sensor, State, Topology


def topo(version, t_apply=0.0, edges=((1, 0), (2, 1), (0, 2)), pinned=None, n=3):
    return Topology(seq=1, t=0, stamp=0, version=version, name="x", n=n, edges=list(edges),
                    pinned={0: 1.0} if pinned is None else pinned, t_apply=t_apply)


def form(version, t_apply=0.0):
    return Formation(seq=1, t=0, stamp=0, version=version, name="hline",
                     offsets={0: (0.0, 0.0), 1: (1.0, 0.0), 2: (2.0, 0.0)}, altitude=1.0,
                     t_apply=t_apply)


def sensor(t=1.0, pos=(0.0, 0.0, 1.0), agent=0):
    return Sensor(seq=int(t * 100) + 1, t=t, stamp=0, id=agent, tick=int(t * 100), pos=pos,
                  vel=(0, 0, 0), acc=(0, 0, 0), att=(0, 0, 0), rate=(0, 0, 0))


def state_of(j, t, pos):
    return State(seq=1, t=t, stamp=0, id=j, tick=int(t * 100), pos=pos, vel=(0, 0, 0),
                 acc=(0, 0, 0), att=(0, 0, 0), topology_version=1, formation_version=2)


def test_waiting_without_formation_commands_nothing():
    a = AgentCore(0)
    cmd, st = a.step(sensor(), {})
    assert st.mode == "waiting" and cmd.u == (0.0, 0.0, 0.0, 0.0)


def test_holds_position_when_it_hears_nobody_and_is_not_pinned():
    a = AgentCore(1)
    a.book.add(topo(1))
    a.book.add(form(2))
    _, st = a.step(sensor(pos=(0.5, 0.5, 1.0), agent=1), {})
    assert st.mode == "holding"
    assert a.info.acc_d == (0.0, 0.0)  # at the held point, at rest


def test_uses_in_neighbours_only_and_reports_them():
    a = AgentCore(1)
    a.book.add(topo(1))
    a.book.add(form(2))
    states = {0: state_of(0, 0.99, (0.0, 0.0, 1.0)), 2: state_of(2, 0.99, (5.0, 0, 1.0))}
    _, st = a.step(sensor(agent=1), states)
    assert set(st.neighbours) == {2}  # edge 2 -> 1 only
    assert abs(st.neighbours[2].age - 0.01) < 1e-9
    assert st.mode == "flying"


def test_stale_neighbour_leaves_the_sums():
    a = AgentCore(1)
    a.book.add(topo(1))
    a.book.add(form(2))
    _, st = a.step(sensor(t=5.0, agent=1), {2: state_of(2, 1.0, (5.0, 0, 1.0))})
    assert st.neighbours == {} and st.mode == "holding"


def test_outputs_always_finite():
    a = AgentCore(0)
    a.book.add(topo(1))
    a.book.add(form(2))
    big = state_of(1, 0.99, (1e5, -1e5, 1.0))
    cmd, _ = a.step(sensor(), {1: big})
    assert np.all(np.isfinite(cmd.u))


def test_decide_then_report_is_step_and_a_configuration_change_is_seen():
    """A host puts every command before it builds a state (decide, then report): the two
    halves give what step gives, and the listening kept between ticks follows a switch."""
    import msgspec
    import pytest

    cores = [AgentCore(1), AgentCore(1)]
    for c in cores:
        c.book.add(topo(1))
        c.book.add(form(2))
        # from t = 2: agent 1 listens to agent 0 instead of agent 2
        c.book.add(topo(3, t_apply=2.0, edges=((0, 1), (1, 2), (2, 0))))
    nb = {0: state_of(0, 0.99, (0.2, 0.0, 1.0)), 2: state_of(2, 0.99, (2.1, 0.0, 1.0))}
    for t in (1.0, 2.0):
        nb = {j: msgspec.structs.replace(st, t=t - 0.01) for j, st in nb.items()}
        s = sensor(t=t, pos=(0.9, 0.1, 1.0), agent=1)
        cmd, st = cores[0].step(s, nb)
        assert cores[1].decide(s, nb) == cmd
        assert cores[1].report() == st
        assert list(st.neighbours) == ([2] if t < 2.0 else [0])
    with pytest.raises(RuntimeError):
        cores[1].report()  # one state per decided tick
