"""The configuration book: every configuration message known, by kind, and the one rule for
which is in force at a sim time (``active_at``).

Agents, simd, the dashboard, the analysis of a recording and the launcher's summary all
answer "which topology (formation, reference, faults) applies at t" with ``active_at``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import TypeVar

from fleetform.bus.messages import (
    KIND_NAMES,
    ConfigMessage,
    DecodeError,
    Reference,
    Topology,
    config_kind,
    decode,
    encode,
)
from fleetform.control.reference import ReferenceError, check_reference
from fleetform.topology.graph import Graph, TopologyError

KEEP_PER_KIND = 32  # configuration messages remembered per kind (current + pending + a few)

M = TypeVar("M", bound=ConfigMessage)


def active_at(msgs: Iterable[M], t: float) -> M | None:
    """The configuration in force at sim time t: the highest version with t_apply <= t."""
    best = None
    for m in msgs:
        if m.t_apply <= t + 1e-9 and (best is None or m.version > best.version):
            best = m
    return best


def _content(msg: ConfigMessage) -> tuple:
    """A message without its transport fields (seq, stamp, t: a republication's own) and
    its signature (which is about the content, not part of it)."""
    return tuple(getattr(msg, f) for f in msg.__struct_fields__
                 if f not in ("seq", "stamp", "t", "sig"))


def config_problem(msg: ConfigMessage) -> str | None:
    """Why an agent would refuse ``msg`` (a graph that cannot be flown, a reference that
    cannot be evaluated), in one line; None if it is sound. Viewers use it too, so they show
    only what the agents can hold."""
    try:
        if isinstance(msg, Topology):
            Graph.build(msg.n, msg.edges, msg.pinned)
        elif isinstance(msg, Reference):
            check_reference(msg.kind, msg.params)
    except (TopologyError, ReferenceError) as exc:
        return str(exc)
    return None


def refusal(msg: ConfigMessage) -> str | None:
    """Why an agent would refuse ``msg`` on arrival, in one line: a field its decoder does
    not admit (docs/wire.md bounds every one) or ``config_problem``; None if it would hold
    it. For what a tool is about to publish: a refused change would only go unconfirmed."""
    try:
        return config_problem(decode(encode(msg), type(msg)))
    except DecodeError as exc:
        return str(exc)


def first_refusal(msgs: Iterable[ConfigMessage]) -> tuple[ConfigMessage, str] | None:
    """The first of ``msgs`` an agent would refuse, and why (``refusal``); None if none."""
    for m in msgs:
        why = refusal(m)
        if why is not None:
            return m, why
    return None


class ConfigBook:
    """Every configuration message this agent (or tool) knows, by kind.

    The active one at sim time t is the highest version whose ``t_apply <= t``, so a
    timeline published in advance applies on the same tick in every agent, and a late
    joiner handed the same messages reaches the same state.
    """

    def __init__(self, verify: Callable[[ConfigMessage], str | None] | None = None) -> None:
        # verify(msg): why a new message is refused (a secured fleet's signature check,
        # bus/signing.py), or None; without it every sound message is held
        self.verify = verify
        self.messages: dict[str, list[ConfigMessage]] = {k: [] for k in KIND_NAMES}
        self.graphs: dict[int, Graph] = {}
        self.changes = 0  # bumped on every accepted message
        # per kind: (changes, lo, hi, message in force for lo <= t < hi), asked every tick
        self._memo: dict[str, tuple[int, float, float, ConfigMessage | None]] = {}

    def add(self, msg: ConfigMessage) -> str | None:
        """Store ``msg``; None if accepted (or already known), else the one-line reason."""
        kind = config_kind(msg).name
        known = self.messages[kind]
        same = next((m for m in known if m.version == msg.version), None)
        if same is not None:
            # versions never collide (bus.messages.make_version): the same version with other
            # content is a mistake or a forgery, never an update
            return None if _content(same) == _content(msg) else \
                f"{kind} version {msg.version} already held with other content"
        why = self.verify(msg) if self.verify is not None else None
        if why is None:
            why = config_problem(msg)
        if why is not None:
            return why
        if isinstance(msg, Topology):
            self.graphs[msg.version] = Graph.build(msg.n, msg.edges, msg.pinned)
        known.append(msg)
        known.sort(key=lambda m: m.version)
        self.changes += 1
        if len(known) > KEEP_PER_KIND:
            dropped = known.pop(0)
            self.graphs.pop(dropped.version, None)
        return None

    def active(self, kind: str, t: float) -> ConfigMessage | None:
        """``active_at`` of this kind's messages, remembered until the next t_apply."""
        memo = self._memo.get(kind)
        if memo is not None and memo[0] == self.changes and memo[1] <= t < memo[2]:
            return memo[3]
        msgs = self.messages[kind]
        due = [m.t_apply for m in msgs if m.t_apply <= t + 1e-9]
        later = [m.t_apply for m in msgs if m.t_apply > t + 1e-9]
        lo = max(due) - 1e-9 if due else float("-inf")
        hi = min(later) - 1e-9 if later else float("inf")
        found = active_at(msgs, t)
        self._memo[kind] = (self.changes, lo, hi, found)
        return found

    def wanted_neighbours(self, agent_id: int, t: float) -> set[int]:
        """In-neighbours of the active topology and of every pending one (subscribe early,
        so a switch does not miss a tick)."""
        out: set[int] = set()
        active = self.active("topology", t)
        for m in self.messages["topology"]:
            if m is active or m.t_apply > t:
                out.update(self.graphs[m.version].in_neighbours(agent_id))
        return out
