"""The whole fleet in one process, no Zenoh: the same Physics, LockstepClock, AgentCore and
NeighbourTracker the daemons run, wired as lockstep wires them (tick k uses neighbour
states of tick k-1).

Used by tests (control properties, the reference table of docs/control-law.md section 6) and by the
benchmark; a lockstep run over Zenoh must produce the same numbers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fleetform.agentd.core import AgentCore
from fleetform.agentd.neighbours import NeighbourTracker
from fleetform.bus.messages import Formation, Reference, State
from fleetform.control.backstepping import Gains
from fleetform.control.contract import load_controller
from fleetform.control.failsafe import LevelDescent
from fleetform.scenarios.scenario import Scenario, timeline
from fleetform.simd.clock import LockstepClock, Verdict
from fleetform.simd.physics import CommandLinks, Physics, SensorLinks, spawn_from
from fleetform.topology.formations import formation_error


@dataclass
class Trace:
    """Per-tick record of an in-process flight."""

    t: np.ndarray  # (T,)
    pos: np.ndarray  # (T, N, 3)
    att: np.ndarray  # (T, N, 3)
    u: np.ndarray  # (T, N, 4)
    formation_error: np.ndarray  # (T,) RMS about the centroid, m
    leader_error: np.ndarray  # (T,) |p_0 - (r + delta_0)|, m
    modes: list[list[str]]
    lost: list[dict[int, dict[int, int]]]  # per tick: agent -> its State.lost

    def at(self, t: float) -> int:
        return int(np.searchsorted(self.t, t - 1e-9))

    def max_error(self, t0: float, t1: float) -> float:
        a, b = self.at(t0), self.at(t1)
        return float(np.max(self.formation_error[a:b]))


def fly(sc: Scenario, n: int | None = None, duration: float | None = None,
        gains: Gains | None = None, extra: list | None = None,
        controller: str | None = None) -> Trace:
    """Fly ``sc`` in-process, its faults (and any ``extra`` configuration messages, e.g. a
    Faults) applied by the same link layer the daemons use: sensor links (simd -> agent),
    state links (agent -> agent), command links (agent -> simd)."""
    n = sc.n_agents(n)
    spec = controller or sc.controller
    cls = load_controller(spec) if spec else None
    options = gains if gains is not None else (dict(sc.gains) if cls else sc.gain_set())
    phys = Physics(spawn_from(sc.spawn(), n, sc.fleet.seed, sc.fleet.area),
                   control_hz=sc.control_hz, physics_hz=sc.physics_hz,
                   failsafe=LevelDescent(control_hz=sc.control_hz))
    clock = LockstepClock()
    for i in range(n):
        clock.alive(i, True)
    agents = [AgentCore(i, params=phys.params, control_hz=sc.control_hz, controller=cls,
                        options=options) if cls else
              AgentCore(i, options, phys.params, sc.control_hz) for i in range(n)]
    for msg in [*timeline(sc, n), *(extra or [])]:
        for a in agents:
            why = a.book.add(msg)
            assert why is None, why
    trackers = [NeighbourTracker(i, sc.control_hz) for i in range(n)]
    cmd_links = CommandLinks(n)
    sensor_links = SensorLinks()
    ticks = round((duration if duration is not None else sc.duration) * sc.control_hz)
    T = ticks
    ts, pos, att, us = np.zeros(T), np.zeros((T, n, 3)), np.zeros((T, n, 3)), np.zeros((T, n, 4))
    ferr, lerr, modes, lost = np.zeros(T), np.zeros(T), [], []
    pending: list[list[State]] = [[] for _ in range(n)]  # published, not yet drained
    last_seq = [0] * n
    for k in range(ticks):
        states: dict[int, State] = {}
        sim_faults = agents[0].book.active("faults", phys.t)  # simd's copy is the same
        fresh = phys.sensors(clock.start_tick(range(n), 0.0))
        for s in sensor_links.send(fresh, sim_faults, phys.t):
            clock.sent(s.id, s.seq)
            if s.seq <= last_seq[s.id]:
                continue  # a sensor overtaken by a newer one: the agent rejects it
            last_seq[s.id] = s.seq
            a, box = agents[s.id], trackers[s.id]
            # what agent i's subscriptions delivered since it last ran
            wanted = a.book.wanted_neighbours(a.id, s.t)
            for st in pending[a.id]:
                if st.id in wanted:
                    box.receive(st)
            pending[a.id] = []
            cmd, st = a.step(s, box.view(s.t, a.book.active("faults", s.t)))
            st.lost = box.lost()
            clock.answer(cmd.id, cmd.seq, cmd.sensor_seq)
            cmd_links.offer(cmd, sim_faults)
            states[a.id] = st
        # every agent answers at once in-process: the clock never waits
        assert clock.poll(0.0).verdict is Verdict.ADVANCE
        clock.end_tick()
        for i in range(n):
            pending[i].extend(states[j] for j in sorted(states) if j != i)
        for due in cmd_links.due(phys.t):
            phys.apply(due)
        ts[k] = phys.t
        pos[k] = phys.positions()
        att[k] = phys.states[:, 6:9]
        us[k] = phys.inputs
        form = agents[0].book.active("formation", phys.t)
        ref = agents[0].book.active("reference", phys.t)
        if isinstance(form, Formation):
            offs = np.array([form.offsets[i] for i in range(n)])
            ferr[k] = formation_error(pos[k], offs)
            if isinstance(ref, Reference):
                if 0 in states:
                    lerr[k] = float(np.linalg.norm(np.array(states[0].target) - pos[k, 0, :2]))
        modes.append([states[i].mode if i in states else "no sensor" for i in range(n)])
        lost.append({i: dict(st.lost) for i, st in states.items()})
        phys.advance()
    return Trace(ts, pos, att, us, ferr, lerr, modes, lost)
