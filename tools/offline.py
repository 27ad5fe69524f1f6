"""The whole fleet in one process, no Zenoh: the same Physics and AgentCore the daemons run,
wired as lockstep wires them (tick k uses neighbour states of tick k-1).

Used by tests (control properties, the reference table of control.md section 6) and by the
benchmark; a lockstep run over Zenoh must produce the same numbers.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from agentd.control.backstepping import Gains
from agentd.core import AgentCore
from bus.messages import Formation, Reference, State
from scenarios import Scenario, timeline
from simd.physics import Physics, spawn_from
from topology.formations import formation_error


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

    def at(self, t: float) -> int:
        return int(np.searchsorted(self.t, t - 1e-9))

    def max_error(self, t0: float, t1: float) -> float:
        a, b = self.at(t0), self.at(t1)
        return float(np.max(self.formation_error[a:b]))


StateHook = Callable[[int, dict[int, State]], dict[int, State]]


def fly(sc: Scenario, n: int | None = None, duration: float | None = None,
        gains: Gains | None = None, neighbour_view: StateHook | None = None) -> Trace:
    """Fly ``sc`` in-process. ``neighbour_view(tick, states)`` may alter the previous tick's
    states each agent gets (fault experiments); by default they pass unchanged."""
    n = sc.n_agents(n)
    gains = gains or sc.gain_set()
    phys = Physics(spawn_from(sc.spawn(), n, sc.fleet.seed, sc.fleet.area),
                   control_hz=sc.control_hz, physics_hz=sc.physics_hz)
    agents = [AgentCore(i, gains, phys.params, sc.control_hz) for i in range(n)]
    for msg in timeline(sc, n):
        for a in agents:
            assert a.book.add(msg) is None
    ticks = round((duration if duration is not None else sc.duration) * sc.control_hz)
    T = ticks
    ts, pos, att, us = np.zeros(T), np.zeros((T, n, 3)), np.zeros((T, n, 3)), np.zeros((T, n, 4))
    ferr, lerr, modes = np.zeros(T), np.zeros(T), []
    prev: dict[int, State] = {}
    for k in range(ticks):
        view = neighbour_view(k, prev) if neighbour_view else prev
        states: dict[int, State] = {}
        for a in agents:
            cmd, st = a.step(phys.sensor(a.id), view)
            phys.apply(cmd)
            states[a.id] = st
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
                lerr[k] = float(np.linalg.norm(np.array(states[0].target) - pos[k, 0, :2]))
        modes.append([states[i].mode for i in range(n)])
        prev = states
        phys.advance()
    return Trace(ts, pos, att, us, ferr, lerr, modes)
