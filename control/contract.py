"""The controller contract: what an agent's controller is given each tick and must return.

Write your own controller as a class with this constructor and ``step`` (docs/controllers.md
walks through one); fly it with ``agentd --controller package.module:Class`` (or
``path/to/file.py:Class``, or ``controller = "..."`` in a scenario). The backstepping
consensus (``fleetform.control.controllers:BacksteppingConsensus``) is the default; the
paper's first-order tanh protocol (``...:TanhConsensus``) is a second.

    class MyController:
        def __init__(self, agent_id: int, params: VehicleParams, control_hz: float,
                     options: Mapping[str, Any]) -> None: ...
        def step(self, s: Situation) -> Decision: ...

The agent (agentd/core.py) does the rest: it picks the configuration in force, hands in
only usable neighbour data (in-neighbours of the active topology, at most ``stale_after``
old, with their ages), keeps the vehicle on the ground until there is a formation, and
checks what comes back: a controller that raises or returns a non-finite input is replaced
for that tick by a level hover (``hover``), the state says ``mode = "fallback"`` and counts
it (``State.controller_errors``), and the agent goes on.

Units are SI, angles radians, sim time seconds; 2-vectors are (x, y) in the world frame.
"""

from __future__ import annotations

import importlib
import importlib.util
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from fleetform.bus.messages import Mode, Reference, Sensor, State
from fleetform.control.backstepping import Gains, altitude_thrust, attitude_torques
from fleetform.control.vehicle import VehicleParams

Vec2 = tuple[float, float]
Inputs = tuple[float, float, float, float]  # U1 (thrust, N), U2, U3, U4 (torques, N m)


@dataclass(slots=True)
class Neighbour:
    """One in-neighbour's latest usable data."""

    state: State  # as it published it: pos, vel, acc, att (its vehicle), acc_d (its demand)
    age: float  # s of sim time between that state's tick and this one (>= one tick)
    offset: Vec2  # its formation offset delta_j, m


@dataclass(slots=True)
class Situation:
    """Everything a controller may use at one tick."""

    agent: int
    t: float  # sim time, s
    control_hz: float
    sensor: Sensor  # its own vehicle now: pos, vel, acc, att (roll, pitch, yaw), rate, landed
    altitude: float  # the formation's altitude, m
    offset: Vec2 | None  # its own formation offset delta_i, m (None: not in this formation)
    target: Vec2  # r + delta_i: where the formation wants it (0, 0 without a reference)
    reference: tuple[Vec2, Vec2, Vec2] | None  # r, r', r'' at t (None: no reference yet)
    reference_msg: Reference | None  # to evaluate r at another time (control.reference)
    pinned: float  # b_i: > 0 when it sees the reference itself (the leader), else 0
    in_neighbours: list[int]  # every in-neighbour of the active topology
    neighbours: dict[int, Neighbour]  # those with usable data now
    directed: bool = False  # the active topology has a one-way edge (topology.graph.Graph)


@dataclass(slots=True)
class Decision:
    """What a controller returns."""

    u: Inputs  # held on the vehicle until the next tick
    mode: Mode = "flying"  # "flying", or "holding" when it keeps its place for want of data
    acc_d: Vec2 = (0.0, 0.0)  # the horizontal acceleration it asked for (out-neighbours of
    # the default controller feed it forward; report 0, 0 if yours has no such notion)


class Controller(Protocol):
    def __init__(self, agent_id: int, params: VehicleParams, control_hz: float,
                 options: Mapping[str, Any]) -> None: ...

    def step(self, s: Situation) -> Decision: ...


class ControllerError(ValueError):
    """A controller that cannot be loaded or built; one-line reason."""


def hover(sensor: Sensor, params: VehicleParams, altitude: float | None = None) -> Inputs:
    """Level hover at ``altitude`` (default: where it is): the fallback for a failing
    controller (altitude and attitude backstepping, eq. 12-13, default gains)."""
    g = Gains()
    ph, th, _ = sensor.att
    z = sensor.pos[2] if altitude is None else altitude
    u1 = altitude_thrust(z, 0.0, 0.0, sensor.pos[2], sensor.vel[2], ph, th, g, params)
    u2, u3, u4 = attitude_torques((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), sensor.att, sensor.rate,
                                  g, params)
    out = (u1, u2, u3, u4)
    return out if all(math.isfinite(c) for c in out) else (params.m * params.g, 0.0, 0.0, 0.0)


def load_controller(spec: str) -> type:
    """``package.module:Class`` or ``path/to/file.py:Class`` -> the class."""
    where, sep, name = spec.rpartition(":")
    if not sep or not where or not name.isidentifier():
        raise ControllerError(f"--controller takes MODULE:CLASS or FILE.py:CLASS, got {spec!r}")
    try:
        if where.endswith(".py"):
            path = Path(where)
            if not path.is_file():
                raise ControllerError(f"controller file {where!r} not found")
            mod_spec = importlib.util.spec_from_file_location(f"controller_{path.stem}", path)
            module = importlib.util.module_from_spec(mod_spec)
            mod_spec.loader.exec_module(module)
        else:
            module = importlib.import_module(where)
    except ControllerError:
        raise
    except Exception as exc:  # noqa: BLE001 - a user's module may fail in any way
        why = str(exc).splitlines()[0] if str(exc) else ""
        raise ControllerError(f"cannot load controller module {where!r}: "
                              f"{type(exc).__name__}: {why}") from None
    cls = getattr(module, name, None)
    if cls is None or not callable(getattr(cls, "step", None)):
        raise ControllerError(f"{where!r} has no controller class {name!r} (a class with a "
                              "step(situation) method)")
    return cls
