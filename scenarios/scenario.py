"""Scenario files (TOML) and their timeline of configuration messages.

A scenario names the fleet (size, spawn), the clock rates, gain overrides and a list of
events; each event sets any of topology, formation (+ altitude) and reference at a sim
time. ``timeline`` turns it into the versioned Topology/Formation/Reference messages with
``t_apply`` that the fleet CLI publishes. Shipped: ``paper.toml`` (docs/control-law.md section 6),
``ring.toml`` and ``swarm.toml`` (n agents).
"""

from __future__ import annotations

import itertools
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Any

import msgspec

from fleetform.bus.faults import rule_problem
from fleetform.bus.messages import (
    ConfigMessage,
    FaultRule,
    Faults,
    Formation,
    Reference,
    Topology,
    config_kind,
)
from fleetform.control.backstepping import Gains, gains_with
from fleetform.control.reference import ReferenceError, check_reference
from fleetform.scenarios.book import first_refusal
from fleetform.topology.formations import check_offsets, formation_offsets
from fleetform.topology.graph import Graph, TopologyError
from fleetform.topology.named import named_topology, pinning

HERE = Path(__file__).parent  # the shipped scenarios sit beside this module


class ScenarioError(ValueError):
    """A scenario that cannot be flown; one-line reason."""


# bounds of what no message checks later (TOML has nan and inf: taken, they flew as nan, or
# failed later in another process's words)
Time = Annotated[float, msgspec.Meta(ge=0.0, le=1e6)]  # s of sim time from the start
Positive = Annotated[float, msgspec.Meta(gt=0.0, le=1e6)]
Coordinate = Annotated[float, msgspec.Meta(ge=-1e6, le=1e6)]  # m
Point = tuple[Coordinate, Coordinate]


class Event(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    t: Time
    topology: str | None = None
    edges: list[tuple[int, int]] | None = None  # explicit graph instead of a name
    pinned: str | dict[str, float] | None = None  # leader | all | none | {"id": b}
    formation: str | None = None
    offsets: dict[str, tuple[float, float]] | None = None  # explicit instead of a name
    spacing: float = 1.0  # (these three: checked as the agents check the formation)
    altitude: float | None = None
    reference: dict[str, Any] | None = None  # {kind = "...", <params>}
    faults: list[dict[str, Any]] | None = None  # FaultRule tables; [] clears
    fault_seed: int = 0


class FleetSpec(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    n: Annotated[int, msgspec.Meta(ge=1)] | None = None
    seed: Annotated[int, msgspec.Meta(ge=0)] = 1  # numpy's generators take >= 0
    area: Positive = 3.0  # spawn uniformly in [-area, area]^2 on the ground
    spawn: dict[str, Point] | None = None


class Scenario(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    name: str
    description: str = ""
    duration: Positive
    control_hz: Positive = 100.0
    physics_hz: Positive = 1000.0
    fleet: FleetSpec = msgspec.field(default_factory=FleetSpec)
    gains: dict[str, Any] = {}
    controller: str | None = None  # MODULE:CLASS or FILE.py:CLASS (docs/controllers.md)
    phases: list[str] = []  # optional names, one per event
    events: list[Event] = []

    def n_agents(self, n: int | None = None) -> int:
        if n is not None and self.fleet.n is not None and n != self.fleet.n:
            any_size = " or ".join(sized_by_n())
            raise ScenarioError(f"scenario {self.name!r} is for {self.fleet.n} agents, "
                                f"not {n}" + (f" (any size: --scenario {any_size})"
                                              if any_size else ""))
        n = n if n is not None else self.fleet.n
        if n is None:
            raise ScenarioError(f"scenario {self.name!r} does not fix the fleet size: give -n")
        if n < 1:
            raise ScenarioError(f"a fleet needs at least one agent, got {n}")
        return n

    def spawn(self) -> dict[int, tuple[float, float]] | None:
        return {int(k): v for k, v in self.fleet.spawn.items()} if self.fleet.spawn else None

    def gain_set(self) -> Gains:
        try:
            return gains_with(self.gains)
        except ValueError as exc:
            raise ScenarioError(f"scenario {self.name!r} gains: {exc}") from None

    def phase_starts(self) -> list[tuple[str, float]]:
        names = self.phases or [f"phase {k}" for k in range(len(self.events))]
        return [(names[k] if k < len(names) else f"phase {k}", e.t)
                for k, e in enumerate(self.events)]


def builtin_names() -> list[str]:
    return sorted(p.stem for p in HERE.glob("*.toml"))


def sized_by_n() -> list[str]:
    """The shipped scenarios that fly any fleet size (they fix no ``fleet.n``)."""
    out = []
    for name in builtin_names():
        try:
            if load(name).fleet.n is None:
                out.append(name)
        except ScenarioError:
            pass
    return out


def load(name_or_path: str) -> Scenario:
    """A shipped scenario by name (``paper``) or a TOML file by path."""
    path = Path(name_or_path)
    if not path.suffix and not path.exists():
        path = HERE / f"{name_or_path}.toml"
        if not path.exists():
            raise ScenarioError(f"no scenario {name_or_path!r} (shipped: "
                                f"{', '.join(builtin_names())}; or give a .toml path)")
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ScenarioError(f"scenario file {str(path)!r} not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: {exc}") from None
    try:
        sc = msgspec.convert(raw, Scenario)
    except msgspec.ValidationError as exc:
        raise ScenarioError(f"{path}: {exc}") from None
    if sc.physics_hz < sc.control_hz:
        raise ScenarioError(f"{path}: physics_hz must be >= control_hz")
    if [e.t for e in sc.events] != sorted(e.t for e in sc.events):
        raise ScenarioError(f"{path}: events must be in time order")
    if sc.controller:
        where, sep, name = sc.controller.rpartition(":")
        if where.endswith(".py") and not Path(where).is_absolute():
            # a controller file named in a scenario is found beside the scenario
            sc.controller = f"{(path.resolve().parent / where)}{sep}{name}"
    else:
        sc.gain_set()  # the default controller's options: checked now, in one line
    return sc


def timeline(sc: Scenario, n: int, t0: float = 0.0, versions: Iterator[int] | None = None,
             stamp: int = 0) -> list[ConfigMessage]:
    """The scenario's events as versioned messages applying at ``t0 + event.t``, numbered
    from ``versions`` (default 1, 2, 3, ...).

    Validates everything (graphs, formations, references) before anything is published."""
    out: list[ConfigMessage] = []
    numbers = versions if versions is not None else itertools.count(1)
    altitude: float | None = None
    offsets: dict[int, tuple[float, float]] | None = None
    form_name = ""
    for ev in sc.events:
        t_apply = t0 + ev.t
        try:
            if ev.topology is not None or ev.edges is not None:
                pins = pinning(ev.pinned if not isinstance(ev.pinned, dict)
                               else {int(k): v for k, v in ev.pinned.items()}, n)
                if ev.edges is not None:
                    g = Graph.build(n, ev.edges, pins)
                    name = ev.topology or "custom"
                else:
                    g = named_topology(ev.topology, n, pins)
                    name = ev.topology
                out.append(Topology(seq=0, t=t0, stamp=stamp, version=next(numbers), name=name, n=n,
                                    edges=list(g.edges), pinned=dict(g.pinned),
                                    t_apply=t_apply))
            if ev.formation is not None or ev.offsets is not None or ev.altitude is not None:
                if ev.offsets is not None:
                    offsets = {int(k): tuple(v) for k, v in ev.offsets.items()}
                    check_offsets(offsets, n)
                    form_name = ev.formation or "custom"
                elif ev.formation is not None:
                    offsets = formation_offsets(ev.formation, n, ev.spacing)
                    form_name = ev.formation
                if ev.altitude is not None:
                    altitude = ev.altitude
                if offsets is None or altitude is None:
                    raise ScenarioError(f"event at t={ev.t}: the first formation needs both "
                                        "offsets and an altitude")
                out.append(Formation(seq=0, t=t0, stamp=stamp, version=next(numbers),
                                     name=form_name,
                                     offsets=offsets, altitude=altitude, t_apply=t_apply))
            if ev.reference is not None:
                params = dict(ev.reference)
                kind = str(params.pop("kind", "hold"))
                full = check_reference(kind, params)
                if kind in ("goto", "circle", "figure8") and "t0" not in params:
                    full["t0"] = t_apply  # trajectories start when they apply
                out.append(Reference(seq=0, t=t0, stamp=stamp, version=next(numbers), kind=kind,
                                     params=full, t_apply=t_apply))
            if ev.faults is not None:
                try:
                    rules = [msgspec.convert(r, FaultRule) for r in ev.faults]
                except msgspec.ValidationError as exc:
                    raise ScenarioError(f"event at t={ev.t}: bad fault rule: {exc}") from None
                why = next(filter(None, (rule_problem(r, n) for r in rules)), None)
                if why:
                    raise ScenarioError(f"event at t={ev.t}: fault rule matches no link: {why}")
                out.append(Faults(seq=0, t=t0, stamp=stamp, version=next(numbers), rules=rules,
                                  seed=ev.fault_seed, t_apply=t_apply))
        except (TopologyError, ReferenceError) as exc:
            raise ScenarioError(f"scenario {sc.name!r}, event at t={ev.t}: {exc}") from None
    refused = first_refusal(out)  # what the agents' decoders admit (else: unconfirmed)
    if refused is not None:
        m, why = refused
        raise ScenarioError(f"scenario {sc.name!r}, event at t={m.t_apply - t0:g}: the "
                            f"agents would refuse its {config_kind(m).name}: {why}")
    return out


def after_the_end(msgs: list[ConfigMessage], duration: float,
                  t0: float = 0.0) -> list[ConfigMessage]:
    """The messages of ``msgs`` that apply at or after the flight's end (``t0 + duration``):
    published and held, never in force in that flight."""
    return [m for m in msgs if m.t_apply >= t0 + duration]
