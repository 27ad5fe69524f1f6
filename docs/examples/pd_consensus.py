"""A user's controller for fleetform: consensus with plain PD loops (docs/controllers.md).

Fly it:  agentd --id 0 --controller docs/examples/pd_consensus.py:PDConsensus
or name it in a scenario:  controller = "pd_consensus.py:PDConsensus"
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from fleetform.control.contract import Decision, Situation
from fleetform.control.vehicle import VehicleParams


class PDConsensus:
    """Each agent steers towards the average place its in-neighbours' positions put it at
    (and the reference, if it sees it), with PD loops on position, altitude and attitude."""

    def __init__(self, agent_id: int, params: VehicleParams, control_hz: float,
                 options: Mapping[str, Any]) -> None:
        self.p = params
        self.kp = float(options.get("kp", 1.5))  # position, 1/s^2
        self.kd = float(options.get("kd", 2.2))  # position, 1/s
        self.tilt = math.radians(float(options.get("tilt_deg", 30.0)))

    def step(self, s: Situation) -> Decision:
        sensor = s.sensor
        x, y, _ = sensor.pos
        vx, vy, _ = sensor.vel
        # where the neighbours (and the reference) say this agent belongs
        goals, speeds = [], []
        for nb in s.neighbours.values():
            (xj, yj, _), (vxj, vyj, _) = nb.state.pos, nb.state.vel
            goals.append((xj - nb.offset[0] + s.offset[0], yj - nb.offset[1] + s.offset[1]))
            speeds.append((vxj, vyj))
        if s.pinned and s.reference is not None:
            goals.append(s.target)
            speeds.append(s.reference[1])
        if not goals or s.offset is None:
            return Decision(u=self._inner(0.0, 0.0, s), mode="holding")
        gx = sum(g[0] for g in goals) / len(goals)
        gy = sum(g[1] for g in goals) / len(goals)
        sx = sum(v[0] for v in speeds) / len(speeds)
        sy = sum(v[1] for v in speeds) / len(speeds)
        ax = self.kp * (gx - x) + self.kd * (sx - vx)
        ay = self.kp * (gy - y) + self.kd * (sy - vy)
        return Decision(u=self._inner(ax, ay, s), acc_d=(ax, ay))

    def _inner(self, ax: float, ay: float, s: Situation) -> tuple[float, float, float, float]:
        """Altitude, position-to-attitude (paper eq. 14-16) and attitude, all PD."""
        p, sensor = self.p, s.sensor
        ph, th, ps = sensor.att
        rp, rq, rr = sensor.rate
        c = max(math.cos(ph) * math.cos(th), 0.5)
        az = 4.0 * (s.altitude - sensor.pos[2]) - 4.0 * sensor.vel[2]
        u1 = min(max(p.m * (p.g + az) / c, 0.0), 2.0 * p.m * p.g)
        lim = math.sin(self.tilt)
        ux, uy = ax / p.g, ay / p.g
        norm = math.hypot(ux, uy)
        if norm > lim:
            ux, uy = ux * lim / norm, uy * lim / norm
        th_d = math.asin(-ux)
        ph_d = math.asin(uy / math.cos(th_d))
        k, d = 150.0, 25.0  # attitude PD, well faster than the position loop
        u2 = (k * (ph_d - ph) - d * rp) / p.l_ix
        u3 = (k * (th_d - th) - d * rq) / p.l_iy
        u4 = (k * (0.0 - ps) - d * rr) / p.l_iz
        return (u1, u2, u3, u4)
