"""One agent's per-tick logic, without I/O: the configuration in force, neighbour selection
and the control step (altitude, consensus, position-to-attitude, attitude).

The daemon (agentd/daemon.py) and the in-process fleet (tools/offline.py) both call
``AgentCore.step``; they only decide which neighbour states they hand in
(agentd/neighbours.py).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from fleetform.bus.messages import (
    Command,
    Formation,
    Mode,
    NeighbourUse,
    Reference,
    Sensor,
    State,
    Topology,
)
from fleetform.control.backstepping import (
    Gains,
    altitude_thrust,
    attitude_torques,
    backstepping_input,
    desired_attitude,
)
from fleetform.control.consensus import consensus_acceleration, tanh_velocity
from fleetform.control.reference import evaluate
from fleetform.control.vehicle import VehicleParams
from fleetform.scenarios.book import ConfigBook


@dataclass
class StepInfo:
    """What one control step decided, for status and tests."""

    mode: Mode = "waiting"
    acc_d: tuple[float, float] = (0.0, 0.0)
    e1: tuple[float, float] = (0.0, 0.0)
    e2: tuple[float, float] = (0.0, 0.0)
    used: dict[int, NeighbourUse] = field(default_factory=dict)
    nonfinite: bool = False


class AgentCore:
    """Agent ``agent_id``'s controller state and per-tick step (pure: no I/O, no clock)."""

    def __init__(self, agent_id: int, gains: Gains | None = None,
                 params: VehicleParams | None = None, control_hz: float = 100.0) -> None:
        self.id = agent_id
        self.gains = (gains or Gains()).check()
        self.params = params or VehicleParams()
        self.control_hz = control_hz
        self.book = ConfigBook()
        self._prev_ang_d: tuple[float, float] | None = None
        self._hold: tuple[float, float] | None = None  # xy held while nobody is heard
        self._cmd_seq = 0
        self._state_seq = 0
        self.nonfinite_count = 0
        self.info = StepInfo()

    # -- horizontal laws ---------------------------------------------------------------
    def _hold_acceleration(self, x: tuple[float, float], v: tuple[float, float]
                           ) -> tuple[float, float]:
        if self._hold is None:
            self._hold = x
        g = self.gains
        ax = backstepping_input(self._hold[0], 0.0, 0.0, x[0], v[0], 0.0, 1.0, g.pos_a1,
                                g.pos_a2)[0]
        ay = backstepping_input(self._hold[1], 0.0, 0.0, x[1], v[1], 0.0, 1.0, g.pos_a1,
                                g.pos_a2)[0]
        return ax, ay

    def _horizontal(self, sensor: Sensor, topo: Topology | None, form: Formation | None,
                    ref: Reference | None, neighbours: Mapping[int, State], info: StepInfo
                    ) -> tuple[tuple[float, float], tuple[float, float]]:
        x = sensor.pos[:2]
        v = sensor.vel[:2]
        t = sensor.t
        if ref is not None:
            r, r_dot, r_ddot = evaluate(ref.kind, ref.params, t)
        else:
            r = r_dot = r_ddot = (0.0, 0.0)
        delta_i = form.offsets.get(self.id) if form is not None else None
        target = (float(r[0] + delta_i[0]), float(r[1] + delta_i[1])) if delta_i else (0.0, 0.0)
        if topo is None or delta_i is None:
            info.mode = "holding"
            return self._hold_acceleration(x, v), target
        graph = self.book.graphs[topo.version]
        b_i = graph.pinned.get(self.id, 0.0) if ref is not None else 0.0
        xj, vj, aj, dj = [], [], [], []
        g = self.gains
        carry = g.delay_model == "reference" and ref is not None
        for j in graph.in_neighbours(self.id):
            st = neighbours.get(j)
            if st is None or j not in form.offsets:
                continue
            age = max(t - st.t, 0.0)
            if age > g.stale_after:
                continue
            info.used[j] = NeighbourUse(seq=st.seq, age=age)
            p, vel = st.pos, st.vel
            a = st.acc_d if g.neighbour_acc_source == "commanded" else st.acc
            if carry and age > 1e-9:
                # a rigid formation following r moves with it: carry the neighbour's data of
                # age tau to now by the reference's own motion over tau (exact in steady state)
                rp, rv, ra = evaluate(ref.kind, ref.params, t - age)
                p = (p[0] + r[0] - rp[0], p[1] + r[1] - rp[1])
                vel = (vel[0] + r_dot[0] - rv[0], vel[1] + r_dot[1] - rv[1])
                a = (a[0] + r_ddot[0] - ra[0], a[1] + r_ddot[1] - ra[1])
                xj.append(p)
            elif g.predict_neighbours and age <= g.predict_max_ticks / self.control_hz + 1e-9:
                xj.append((p[0] + vel[0] * age, p[1] + vel[1] * age))
            else:
                xj.append(p)
            fresh = age <= g.fresh_acc_ticks / self.control_hz + 1e-9
            if fresh or not g.latency_compensation:
                aj.append(a)
            else:
                # a delayed acceleration fed forward closes a loop with too little phase
                # margin; in steady state every agent of a rigid formation accelerates as
                # the reference does, so that is what stands in for it (0 while it holds)
                aj.append(r_ddot if carry else (0.0, 0.0))
            vj.append(vel)
            dj.append(form.offsets[j])
        if not xj and b_i == 0.0:
            info.mode = "holding"  # hears nobody and does not see the reference
            return self._hold_acceleration(x, v), target
        self._hold = None
        info.mode = "flying"
        a_ij = [1.0] * len(xj)
        g = self.gains
        if g.law == "tanh":
            v_d = tanh_velocity(x, delta_i, xj, dj, a_ij, b_i, r, g.tanh_k)
            return (g.tanh_kv * (v_d[0] - v[0]), g.tanh_kv * (v_d[1] - v[1])), target
        acc, e1, e2 = consensus_acceleration(x, v, delta_i, xj, vj, aj, dj, a_ij, b_i, r, r_dot,
                                             r_ddot, g.pos_a1, g.pos_a2, g.neighbour_acc,
                                             g.degree_normalized, g.approach_speed_max,
                                             g.coupling_max)
        info.e1, info.e2 = e1, e2
        return acc, target

    # -- the step ------------------------------------------------------------------------
    def step(self, sensor: Sensor, neighbours: Mapping[int, State], stamp: int = 0
             ) -> tuple[Command, State]:
        """Compute tick ``sensor.tick``: the command for the vehicle and the state to publish.

        ``neighbours`` maps in-neighbour ids to the state to use (the daemon picks it:
        previous tick in lockstep, latest in realtime)."""
        info = StepInfo()
        t = sensor.t
        topo = self.book.active("topology", t)
        form = self.book.active("formation", t)
        ref = self.book.active("reference", t)
        g, prm = self.gains, self.params
        ph, th, ps = sensor.att
        if form is None:
            info.mode = "waiting"
            u = (0.0, 0.0, 0.0, 0.0)
            target = (0.0, 0.0)
            self._prev_ang_d = None
        else:
            u1 = altitude_thrust(form.altitude, 0.0, 0.0, sensor.pos[2], sensor.vel[2], ph, th,
                                 g, prm)
            acc, target = self._horizontal(sensor, topo, form, ref, neighbours, info)
            ph_d, th_d = desired_attitude(acc[0], acc[1], u1, g, prm)
            if self._prev_ang_d is not None and math.isfinite(g.att_slew_max):
                # a step of the desired angle is followed at a rate the attitude loop can
                # track, so the tilt does not overshoot its limit after a switch
                step = g.att_slew_max / self.control_hz
                p0, t0 = self._prev_ang_d
                ph_d = min(max(ph_d, p0 - step), p0 + step)
                th_d = min(max(th_d, t0 - step), t0 + step)
            # what it will get, not what it asked: the tilt limit caps it (eq. 15-16 inverted
            # at the hover thrust the mapping assumes on the way in)
            thrust = max(u1, 0.5 * prm.m * prm.g)
            info.acc_d = (-math.sin(th_d) * thrust / prm.m,
                          math.cos(th_d) * math.sin(ph_d) * thrust / prm.m)
            if g.rate_feedforward and self._prev_ang_d is not None:
                lim = g.rate_ff_max  # a jump of the desired angle is not a rate to follow
                rate_d = (min(max((ph_d - self._prev_ang_d[0]) * self.control_hz, -lim), lim),
                          min(max((th_d - self._prev_ang_d[1]) * self.control_hz, -lim), lim),
                          0.0)
            else:
                rate_d = (0.0, 0.0, 0.0)
            self._prev_ang_d = (ph_d, th_d)
            u2, u3, u4 = attitude_torques((ph_d, th_d, 0.0), rate_d, sensor.att, sensor.rate,
                                          g, prm)
            u = (u1, u2, u3, u4)
            if form.altitude <= 0.0 and sensor.landed:
                info.mode = "landed"
                u = (0.0, 0.0, 0.0, 0.0)
            elif sensor.landed and info.mode == "flying":
                info.mode = "takeoff"
        if not all(math.isfinite(c) for c in u):
            # Defence in depth: decoders bound every input, but never let NaN reach U.
            self.nonfinite_count += 1
            info.nonfinite = True
            u = (prm.m * prm.g, 0.0, 0.0, 0.0)
        self.info = info
        self._cmd_seq += 1
        self._state_seq += 1
        cmd = Command(seq=self._cmd_seq, t=t, stamp=stamp, id=self.id, sensor_seq=sensor.seq,
                      tick=sensor.tick, u=u)
        state = State(seq=self._state_seq, t=t, stamp=stamp, id=self.id, tick=sensor.tick,
                      pos=sensor.pos, vel=sensor.vel, acc=sensor.acc, att=sensor.att,
                      topology_version=topo.version if topo else 0,
                      formation_version=form.version if form else 0,
                      reference_version=ref.version if ref else 0,
                      neighbours=info.used, mode=info.mode, target=target, u=u,
                      acc_d=info.acc_d)
        return cmd, state
