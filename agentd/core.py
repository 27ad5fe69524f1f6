"""One agent's per-tick logic, without I/O: the configuration in force, which neighbour
data is usable, the controller (control/contract.py: the backstepping consensus by default,
or one of the user's), and the checks around it.

The daemon (agentd/daemon.py) and the in-process fleet (tools/offline.py) both call
``AgentCore.step``; they only decide which neighbour states they hand in
(agentd/neighbours.py).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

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
from fleetform.control.backstepping import Gains
from fleetform.control.contract import Inputs, Neighbour, Situation, Vec2, hover
from fleetform.control.controllers import BacksteppingConsensus
from fleetform.control.reference import evaluate
from fleetform.control.vehicle import VehicleParams
from fleetform.scenarios.book import ConfigBook

STALE_AFTER = 0.5  # s: default age past which a neighbour's data is not handed in


@dataclass(slots=True)
class StepInfo:
    """What one control step decided, for status and tests."""

    mode: Mode = "waiting"
    acc_d: tuple[float, float] = (0.0, 0.0)
    used: dict[int, NeighbourUse] = field(default_factory=dict)
    nonfinite: bool = False
    error: str = ""  # why the controller failed this tick ("" if it did not)


def _finite4(u: tuple[float, float, float, float]) -> bool:
    isfinite = math.isfinite
    return isfinite(u[0]) and isfinite(u[1]) and isfinite(u[2]) and isfinite(u[3])


class AgentCore:
    """Agent ``agent_id``'s controller and per-tick step (pure: no I/O, no clock).

    ``controller``: a class of the contract (default BacksteppingConsensus), built with
    ``options`` (``gains`` is the default controller's options as a Gains)."""

    def __init__(self, agent_id: int, gains: Gains | None = None,
                 params: VehicleParams | None = None, control_hz: float = 100.0,
                 controller: type | None = None, options: Mapping[str, Any] | None = None
                 ) -> None:
        self.id = agent_id
        self.params = params or VehicleParams()
        self.control_hz = control_hz
        self.book = ConfigBook()
        cls = controller or BacksteppingConsensus
        opts: Any = gains if gains is not None and options is None else dict(options or {})
        self.controller = cls(agent_id, self.params, control_hz, opts)
        self.gains = getattr(self.controller, "gains", None)
        self.stale_after = getattr(self.gains, "stale_after", STALE_AFTER)
        self._cmd_seq = 0
        self._state_seq = 0
        self.nonfinite_count = 0
        self.controller_errors = 0
        self.info = StepInfo()
        self._decided: tuple | None = None  # what report() builds the state from
        self._listening_memo: tuple | None = None

    def _in_force(self, t: float) -> tuple[Formation | None, Topology | None, Reference | None]:
        """(formation, topology, reference) in force at t, looked up once per step."""
        book = self.book
        return book.active("formation", t), book.active("topology", t), \
            book.active("reference", t)

    def _listening(self, form: Formation, topo: Topology | None, ref: Reference | None
                   ) -> tuple[tuple[float, float] | None, float, list[tuple[int, Any]],
                              tuple[int, ...], bool]:
        """(delta_i, b_i, [(j, delta_j) for the in-neighbours j in the formation], those
        j, whether the graph is directed) under this configuration; the same every tick
        until it changes, so it is kept."""
        memo = self._listening_memo
        if memo is not None and memo[0] is form and memo[1] is topo and \
                memo[2] == (ref is not None):
            return memo[3]
        delta_i = form.offsets.get(self.id)
        listened: list[tuple[int, Any]] = []
        pinned = 0.0
        directed = False
        if topo is not None and delta_i is not None:
            graph = self.book.graphs[topo.version]
            directed = graph.directed
            pinned = graph.pinned.get(self.id, 0.0) if ref is not None else 0.0
            listened = [(j, form.offsets[j]) for j in graph.in_neighbours(self.id)
                        if j in form.offsets]
        value = (delta_i, pinned, listened, tuple(j for j, _ in listened), directed)
        self._listening_memo = (form, topo, ref is not None, value)
        return value

    def situation(self, sensor: Sensor, neighbours: Mapping[int, State], info: StepInfo,
                  form: Formation | None, topo: Topology | None, ref: Reference | None
                  ) -> Situation | None:
        """What the controller gets this tick, under the configuration in force (None: no
        formation yet)."""
        t = sensor.t
        if form is None:
            return None
        reference = evaluate(ref.kind, ref.params, t) if ref is not None else None
        delta_i, pinned, listened, in_nb, directed = self._listening(form, topo, ref)
        r = reference[0] if reference is not None else (0.0, 0.0)
        target = (float(r[0] + delta_i[0]), float(r[1] + delta_i[1])) if delta_i else (0.0, 0.0)
        usable: dict[int, Neighbour] = {}
        used = info.used
        stale_after = self.stale_after
        for j, offset in listened:
            st = neighbours.get(j)
            if st is None:
                continue
            age = max(t - st.t, 0.0)
            if age > stale_after:
                continue  # stale data leaves the sums (the degree is renormalised)
            usable[j] = Neighbour(st, age, offset)
            used[j] = NeighbourUse(seq=st.seq, age=age)
        return Situation(agent=self.id, t=t, control_hz=self.control_hz, sensor=sensor,
                         altitude=form.altitude, offset=delta_i, target=target,
                         reference=reference, reference_msg=ref, pinned=pinned,
                         in_neighbours=list(in_nb), neighbours=usable, directed=directed)

    def _decide(self, s: Situation, info: StepInfo) -> tuple[Inputs, Mode, Vec2]:
        """The controller's decision as checked plain values (u, mode, acc_d), or a level
        hover if it fails (reported, never fatal)."""
        try:
            d = self.controller.step(s)
            u = tuple(map(float, d.u))
            if len(u) != 4 or not _finite4(u):
                raise ValueError(f"non-finite or malformed inputs {d.u!r}")
            ax, ay = d.acc_d
            return u, d.mode if d.mode in ("flying", "holding") else "flying", \
                (float(ax), float(ay))
        except Exception as exc:  # noqa: BLE001 - a user's controller may fail in any way
            self.controller_errors += 1
            info.error = f"{type(exc).__name__}: {exc}"[:200]
            return hover(s.sensor, self.params, s.altitude), "fallback", (0.0, 0.0)

    # -- the step ------------------------------------------------------------------------
    def step(self, sensor: Sensor, neighbours: Mapping[int, State], stamp: int = 0
             ) -> tuple[Command, State]:
        """Compute tick ``sensor.tick``: the command for the vehicle and the state to publish.

        ``neighbours`` maps in-neighbour ids to the state to use (the daemon picks it:
        previous tick in lockstep, latest in realtime)."""
        return self.decide(sensor, neighbours, stamp), self.report()

    def decide(self, sensor: Sensor, neighbours: Mapping[int, State], stamp: int = 0
               ) -> Command:
        """The first half of ``step``: the command. ``report`` then gives the state of
        the same tick; a host puts every command before it builds any state, since the
        vehicles wait for commands and only neighbours (a tick later) for states."""
        info = StepInfo()
        t = sensor.t
        form, topo, ref = self._in_force(t)
        s = self.situation(sensor, neighbours, info, form, topo, ref)
        prm = self.params
        if s is None:
            info.mode = "waiting"
            u: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
            target = (0.0, 0.0)
            reset = getattr(self.controller, "reset", None)
            if reset is not None:
                reset()
        else:
            u, info.mode, info.acc_d = self._decide(s, info)
            target = s.target
            if s.altitude <= 0.0 and sensor.landed:
                info.mode = "landed"
                u = (0.0, 0.0, 0.0, 0.0)
            elif sensor.landed and info.mode == "flying":
                info.mode = "takeoff"
        if not _finite4(u):
            # Defence in depth: decoders bound every input, but never let NaN reach U.
            self.nonfinite_count += 1
            info.nonfinite = True
            u = (prm.m * prm.g, 0.0, 0.0, 0.0)
        self.info = info
        self._cmd_seq += 1
        self._decided = (sensor, stamp, form, topo, ref, target, u)
        return Command(seq=self._cmd_seq, t=t, stamp=stamp, id=self.id, sensor_seq=sensor.seq,
                       tick=sensor.tick, u=u)

    def report(self) -> State:
        """The state of the tick ``decide`` last computed (once per decide)."""
        if self._decided is None:
            raise RuntimeError("report() without a decide() before it")
        sensor, stamp, form, topo, ref, target, u = self._decided
        self._decided = None
        info = self.info
        self._state_seq += 1
        return State(seq=self._state_seq, t=sensor.t, stamp=stamp, id=self.id,
                     tick=sensor.tick, pos=sensor.pos, vel=sensor.vel, acc=sensor.acc,
                     att=sensor.att, topology_version=topo.version if topo else 0,
                     formation_version=form.version if form else 0,
                     reference_version=ref.version if ref else 0,
                     neighbours=info.used, mode=info.mode, target=target, u=u,
                     acc_d=info.acc_d, controller_errors=self.controller_errors)
