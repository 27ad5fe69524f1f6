"""The controllers that ship with fleetform, on the contract of control/contract.py.

``BacksteppingConsensus`` (the default): altitude backstepping (eq. 12), the consensus and
formation law (eq. 22-38, corrected; degree-normalised and bounded, docs/control-law.md
section 4b) over the neighbours' data carried to now (the delay policy of docs/faults.md),
position to attitude (eq. 14-16) within the tilt limit, attitude backstepping (eq. 13) with
the desired-angle rate. ``TanhConsensus``: the paper's first-order protocol (eq. 20-21)
with a velocity loop instead of the consensus backstepping, the same inner loops.
Options are the fields of ``Gains`` (``--gain NAME=VALUE``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from fleetform.control.backstepping import (
    Gains,
    altitude_thrust,
    attitude_torques,
    backstepping_input,
    desired_attitude,
    gains_with,
)
from fleetform.control.consensus import consensus_acceleration, tanh_velocity
from fleetform.control.contract import Decision, Situation
from fleetform.control.reference import evaluate
from fleetform.control.vehicle import VehicleParams

Vec2 = tuple[float, float]


class BacksteppingConsensus:
    """The default controller."""

    def __init__(self, agent_id: int, params: VehicleParams, control_hz: float,
                 options: Mapping[str, Any] | Gains) -> None:
        self.id = agent_id
        self.params = params
        self.control_hz = control_hz
        self.gains = options.check() if isinstance(options, Gains) else gains_with(options)
        self._prev_ang_d: tuple[float, float] | None = None
        self._hold: Vec2 | None = None  # xy held while nobody is heard
        self.e1: Vec2 = (0.0, 0.0)
        self.e2: Vec2 = (0.0, 0.0)
        g = self.gains
        # per-tick constants, computed once (the same floats as computed in the step)
        self._fresh_age = g.fresh_acc_ticks / control_hz + 1e-9
        self._predict_age = g.predict_max_ticks / control_hz + 1e-9
        self._commanded = g.neighbour_acc_source == "commanded"
        self._carry_model = g.delay_model == "reference"
        self._carry_memo: tuple = (None, None, None)  # (reference, time, r at that time)

    def reset(self) -> None:
        """On the ground, waiting for a formation: forget the previous desired angle."""
        self._prev_ang_d = None

    # -- horizontal ------------------------------------------------------------------------
    def _hold_acceleration(self, x: Vec2, v: Vec2) -> Vec2:
        if self._hold is None:
            self._hold = x
        g = self.gains
        return (backstepping_input(self._hold[0], 0.0, 0.0, x[0], v[0], 0.0, 1.0, g.pos_a1,
                                   g.pos_a2)[0],
                backstepping_input(self._hold[1], 0.0, 0.0, x[1], v[1], 0.0, 1.0, g.pos_a1,
                                   g.pos_a2)[0])

    def horizontal(self, s: Situation) -> tuple[Vec2, str]:
        """The desired horizontal acceleration and the mode (flying, or holding)."""
        x = s.sensor.pos[:2]
        v = s.sensor.vel[:2]
        if s.offset is None or not s.in_neighbours and s.pinned == 0.0:
            return self._hold_acceleration(x, v), "holding"
        zero = (0.0, 0.0)
        r, r_dot, r_ddot = s.reference if s.reference is not None else (zero, zero, zero)
        ref = s.reference_msg
        g = self.gains
        carry = self._carry_model and ref is not None
        commanded = self._commanded
        xj, vj, aj, dj = [], [], [], []
        neighbours = s.neighbours
        for j in s.in_neighbours:
            nb = neighbours.get(j)
            if nb is None:
                continue
            st, age = nb.state, nb.age
            p, vel = st.pos, st.vel
            a = st.acc_d if commanded else st.acc
            if carry and age > 1e-9:
                # a rigid formation following r moves with it: carry the neighbour's data of
                # age tau to now by the reference's own motion over tau (exact in steady state)
                rp, rv, ra = self._reference_at(ref, s.t - age)
                p = (p[0] + r[0] - rp[0], p[1] + r[1] - rp[1])
                vel = (vel[0] + r_dot[0] - rv[0], vel[1] + r_dot[1] - rv[1])
                a = (a[0] + r_ddot[0] - ra[0], a[1] + r_ddot[1] - ra[1])
                xj.append(p)
            elif g.predict_neighbours and age <= self._predict_age:
                xj.append((p[0] + vel[0] * age, p[1] + vel[1] * age))
            else:
                xj.append(p)
            if age <= self._fresh_age or not g.latency_compensation:
                aj.append(a)
            else:
                # a delayed acceleration fed forward closes a loop with too little phase
                # margin; in steady state every agent of a rigid formation accelerates as
                # the reference does, so that is what stands in for it (0 while it holds)
                aj.append(r_ddot if carry else zero)
            vj.append(vel)
            dj.append(nb.offset)
        b_i = s.pinned
        if not xj and b_i == 0.0:
            return self._hold_acceleration(x, v), "holding"  # hears nobody, no reference
        self._hold = None
        return self.consensus(x, v, s.offset, xj, vj, aj, dj, b_i, r, r_dot, r_ddot,
                              s.directed), "flying"

    def _reference_at(self, ref, t: float) -> tuple[Vec2, Vec2, Vec2]:
        """r, r', r'' at t; neighbours of one age share it, so the last one is kept."""
        memo_ref, memo_t, value = self._carry_memo
        if memo_ref is ref and memo_t == t:
            return value
        value = evaluate(ref.kind, ref.params, t)
        self._carry_memo = (ref, t, value)
        return value

    def consensus(self, x: Vec2, v: Vec2, delta_i: Vec2, xj: list[Vec2], vj: list[Vec2],
                  aj: list[Vec2], dj: list[Vec2], b_i: float, r: Vec2, r_dot: Vec2,
                  r_ddot: Vec2, directed: bool = False) -> Vec2:
        g = self.gains
        if g.law == "tanh":
            return self._tanh(x, v, delta_i, xj, dj, b_i, r)
        share = g.neighbour_feedforward_directed if directed else g.neighbour_feedforward
        acc, self.e1, self.e2 = consensus_acceleration(
            x, v, delta_i, xj, vj, aj, dj, [1.0] * len(xj), b_i, r, r_dot, r_ddot, g.pos_a1,
            g.pos_a2, g.neighbour_acc, g.degree_normalized, g.approach_speed_max,
            g.coupling_max, share)
        return acc

    def _tanh(self, x, v, delta_i, xj, dj, b_i, r) -> Vec2:
        g = self.gains
        v_d = tanh_velocity(x, delta_i, xj, dj, [1.0] * len(xj), b_i, r, g.tanh_k)
        return g.tanh_kv * (v_d[0] - v[0]), g.tanh_kv * (v_d[1] - v[1])

    # -- the step ------------------------------------------------------------------------
    def step(self, s: Situation) -> Decision:
        g, prm, sensor = self.gains, self.params, s.sensor
        ph, th, _ = sensor.att
        u1 = altitude_thrust(s.altitude, 0.0, 0.0, sensor.pos[2], sensor.vel[2], ph, th, g, prm)
        acc, mode = self.horizontal(s)
        ph_d, th_d = desired_attitude(acc[0], acc[1], u1, g, prm)
        prev = self._prev_ang_d
        if prev is not None and math.isfinite(g.att_slew_max):
            # a step of the desired angle followed at a rate the attitude loop can track
            step = g.att_slew_max / self.control_hz
            ph_d = min(max(ph_d, prev[0] - step), prev[0] + step)
            th_d = min(max(th_d, prev[1] - step), prev[1] + step)
        # what it will get, not what it asked: the tilt limit caps it (eq. 15-16 inverted at
        # the thrust the mapping used)
        thrust = max(u1, 0.5 * prm.m * prm.g)
        acc_d = (-math.sin(th_d) * thrust / prm.m,
                 math.cos(th_d) * math.sin(ph_d) * thrust / prm.m)
        if g.rate_feedforward and prev is not None:
            lim = g.rate_ff_max  # a jump of the desired angle is not a rate to follow
            rate_d = (min(max((ph_d - prev[0]) * self.control_hz, -lim), lim),
                      min(max((th_d - prev[1]) * self.control_hz, -lim), lim), 0.0)
        else:
            rate_d = (0.0, 0.0, 0.0)
        self._prev_ang_d = (ph_d, th_d)
        u2, u3, u4 = attitude_torques((ph_d, th_d, 0.0), rate_d, sensor.att, sensor.rate, g,
                                      prm)
        return Decision(u=(u1, u2, u3, u4), mode=mode, acc_d=acc_d)


class TanhConsensus(BacksteppingConsensus):
    """The paper's first-order protocol (eq. 20-21): desired velocity
    v_i = -k tanh(sum_j a_ij ((x_i - d_i) - (x_j - d_j)) - b_i (r + d_i - x_i)), tracked
    by a velocity loop; the same altitude and attitude loops as the default."""

    def consensus(self, x: Vec2, v: Vec2, delta_i: Vec2, xj: list[Vec2], vj: list[Vec2],
                  aj: list[Vec2], dj: list[Vec2], b_i: float, r: Vec2, r_dot: Vec2,
                  r_ddot: Vec2, directed: bool = False) -> Vec2:
        return self._tanh(x, v, delta_i, xj, dj, b_i, r)
