"""The dashboard's model of a fleet: what it has heard, and figures derived from it.

Pure data, fed by ``fleet dash`` (live or replay) and by tests with synthetic messages. Times
are wall-clock seconds passed in by the caller, so the model never reads a clock itself.
"""

from __future__ import annotations

import itertools
import math
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field

from fleetform.bus import keys
from fleetform.bus.messages import (
    KIND_NAMES,
    ConfigMessage,
    Faults,
    Formation,
    Reference,
    SimStatus,
    State,
    Topology,
    config_kind,
    describe_version,
)
from fleetform.scenarios.book import KEEP_PER_KIND, active_at, config_problem

LOST_AFTER = 1.0  # s without a state: an agent is shown as lost
STALE_AGE = 0.1  # s: a link whose data is older than this is stale
WINDOW = 100  # ticks for loss rate, loop rate and jitter


@dataclass
class AgentView:
    id: int
    state: State | None = None
    seen: float = 0.0  # wall time of the last state
    alive: bool | None = None  # liveliness: None = unknown
    stamps: deque = field(default_factory=lambda: deque(maxlen=WINDOW))  # (tick, stamp s)
    used: deque = field(default_factory=lambda: deque(maxlen=WINDOW))  # (expected, used) sets
    losses: deque = field(default_factory=lambda: deque(maxlen=WINDOW))  # (tick, lost counts)
    # per in-neighbour, over ``used``: ticks it was expected, ticks its data was used (kept
    # as the window moves, so a link's loss costs nothing to read at a hundred agents)
    expected_n: Counter = field(default_factory=Counter)
    used_n: Counter = field(default_factory=Counter)
    first_tick: int | None = None  # of the first state seen from it (its links count after)

    silent: bool = False  # simd says: fed sensors, no command for 0.5 s (hung, cut off)

    def mode(self, now: float) -> str:
        if self.alive is False or self.state is None or now - self.seen > LOST_AFTER:
            return "lost"
        if self.silent:
            return "silent"
        if self.state.mode in ("waiting", "landed"):
            return "landed"
        if self.state.mode in ("holding", "fallback"):
            return self.state.mode  # fallback: its controller failed, hovering level
        return "flying"

    def loop_rate(self) -> tuple[float, float]:
        """Control loop rate (Hz) and jitter (ms): as the agent measures it, or else from
        the ticks and stamps of the states received (jitter only from consecutive ticks,
        so none from a thinned view stream)."""
        if self.state is not None and self.state.loop_hz > 0:
            return self.state.loop_hz, self.state.loop_jitter_ms
        if len(self.stamps) < 3:
            return float("nan"), float("nan")
        (k0, s0), (k1, s1) = self.stamps[0], self.stamps[-1]
        if k1 <= k0 or s1 <= s0:
            return float("nan"), float("nan")
        s = list(self.stamps)
        d = [b[1] - a[1] for a, b in zip(s, s[1:], strict=False) if b[0] == a[0] + 1]
        jitter = float("nan")
        if len(d) >= 2:
            mean = sum(d) / len(d)
            jitter = math.sqrt(sum((x - mean) ** 2 for x in d) / len(d)) * 1e3
        return (k1 - k0) / (s1 - s0), jitter

    def note_use(self, expected: set[int], got: set[int]) -> None:
        """One tick's expected in-neighbours and those whose data the agent used."""
        if len(self.used) == self.used.maxlen:
            old_expected, old_got = self.used[0]
            self.expected_n.subtract(old_expected)
            self.used_n.subtract(old_expected & old_got)
        self.used.append((expected, got))
        self.expected_n.update(expected)
        self.used_n.update(expected & got)

    def link_loss(self, j: int | None = None) -> float:
        """Recent loss rate on incoming links: states the link layer lost per tick (from the
        agent's own ``lost`` counters), else the fraction of ticks with nothing to use."""
        if len(self.losses) >= 2:
            (k0, l0), (k1, l1) = self.losses[0], self.losses[-1]
            if k1 > k0 and (l0 or l1):
                ids = [j] if j is not None else sorted(set(l0) | set(l1))
                lost = sum(l1.get(k, 0) - l0.get(k, 0) for k in ids)
                return lost / ((k1 - k0) * max(len(ids), 1))
        if j is None:
            exp, used = sum(self.expected_n.values()), sum(self.used_n.values())
        else:
            exp, used = self.expected_n[j], self.used_n[j]
        return 1.0 - used / exp if exp else float("nan")


@dataclass
class Event:
    wall: float
    text: str
    level: str = "info"  # info | warn
    what: str = ""  # an agent event's happening (" joined", ": takeoff -> flying")
    ids: list[int] = field(default_factory=list)  # the agents it happened to


# s: the same thing happening to many agents within this of its first is one line ("agents
# 0-99 joined"), looked for among the last MERGE_LOOKBACK events (a hundred agents' joins,
# tokens and take-offs arrive interleaved); else a fleet of 100 filled the log with itself
MERGE_WITHIN = 1.0
MERGE_LOOKBACK = 8


def agents_text(ids: list[int], what: str) -> str:
    return f"agent {ids[0]}{what}" if len(ids) == 1 else f"agents {keys.ids_spec(ids)}{what}"


class FleetModel:
    """Everything the dashboard shows, updated message by message."""

    def __init__(self, endpoint: str = "", source: str = "live",
                 verify: Callable[[ConfigMessage], str | None] | None = None) -> None:
        self.endpoint = endpoint
        self.source = source
        self.verify = verify  # a secured fleet's signature check: shown only if the agents
        # would hold it (bus/signing.py)
        self.agents: dict[int, AgentView] = {}
        self.status: SimStatus | None = None
        self.status_seen = 0.0
        self.topologies: dict[int, Topology] = {}
        self.formations: dict[int, Formation] = {}
        self.references: dict[int, Reference] = {}
        self.faults: dict[int, Faults] = {}
        self.events: deque[Event] = deque(maxlen=200)
        self.rejected: dict[str, int] = {}
        self._in_force: dict[str, int | None] = dict.fromkeys(KIND_NAMES)
        self._stores = {"topology": self.topologies, "formation": self.formations,
                        "reference": self.references, "faults": self.faults}
        # per topology version: receiver -> its in-neighbours (around a switch, rows and
        # states are on two versions at once)
        self._in_nbrs: dict[int, dict[int, set[int]]] = {}
        self._updates = 0  # bumped by every state, status and configuration
        self._errors: tuple[int, dict[int, float]] = (-1, {})  # (updates, formation errors)

    def in_neighbours(self, topo: Topology) -> dict[int, set[int]]:
        """Receiver -> the agents it listens to in ``topo`` (built once per version)."""
        m = self._in_nbrs.get(topo.version)
        if m is None:
            m = self._in_nbrs[topo.version] = {}
            for j, i in topo.edges:
                m.setdefault(i, set()).add(j)
        return m

    # -- updates -------------------------------------------------------------------------
    def agent(self, i: int) -> AgentView:
        a = self.agents.get(i)
        if a is None:
            a = self.agents[i] = AgentView(i)
        return a

    def _agent_event(self, now: float, i: int, what: str, level: str = "info") -> None:
        """``what`` happened to agent i: a line of its own, or added to the line of the same
        happening to other agents a moment ago (``MERGE_WITHIN``)."""
        for ev in itertools.islice(reversed(self.events), MERGE_LOOKBACK):
            if ev.what == what and ev.level == level and now - ev.wall <= MERGE_WITHIN:
                if i not in ev.ids:
                    ev.ids.append(i)
                    ev.text = agents_text(sorted(ev.ids), what)
                return
        self.events.append(Event(now, agents_text([i], what), level, what, [i]))

    def on_state(self, st: State, now: float) -> None:
        a = self.agent(st.id)
        if a.state is None or now - a.seen > LOST_AFTER:
            what = "joined" if a.state is None else "back"
            self._agent_event(now, st.id, f" {what}")
        prev_mode = a.state.mode if a.state else None
        a.state, a.seen = st, now
        a.stamps.append((st.tick, st.stamp / 1e9))
        a.losses.append((st.tick, dict(st.lost)))
        if a.first_tick is None or st.tick < a.first_tick:  # (a new flight counts from 0)
            a.first_tick = st.tick
        topo = self.active("topology", st.t)
        if topo is not None:
            # a link is expected to deliver only after its sender's first state: before, a
            # fleet just started had nothing to use on its first tick, and a lossless one
            # showed 1-3 % in-loss until the window moved past it
            agents = self.agents
            expected = {j for j in self.in_neighbours(topo).get(st.id, ())
                        if j in agents and agents[j].first_tick is not None and
                        agents[j].first_tick < st.tick}
            a.note_use(expected, set(st.neighbours))
        self._updates += 1
        if prev_mode is not None and prev_mode != st.mode:
            self._agent_event(now, st.id, f": {prev_mode} -> {st.mode}")
        for key, n in st.rejected.items():
            old = self.rejected.get(key, 0)
            if n > old:
                self.events.append(Event(now, f"agent {st.id} rejected {n - old} on {key}",
                                         "warn"))
                self.rejected[key] = n

    def on_alive(self, i: int, alive: bool, now: float) -> None:
        a = self.agent(i)
        if a.alive != alive:
            self._agent_event(now, i, " up" if alive else " gone", "info" if alive else "warn")
        a.alive = alive

    def on_status(self, st: SimStatus, now: float) -> None:
        self._updates += 1  # sim time moved: the formation in force may have changed
        if self.status is None:
            self.events.append(Event(now, f"simd: {len(st.vehicles)} vehicles, {st.clock} clock"))
        self.status, self.status_seen = st, now
        silent = set(st.silent)
        for i in silent | {i for i, a in self.agents.items() if a.silent}:
            a = self.agent(i)
            if (i in silent) != a.silent:
                a.silent = i in silent
                what = "not answering" if a.silent else "answers again"
                self._agent_event(now, i, f" {what}", "warn" if a.silent else "info")
        self._note_switches(now)

    def _note_switches(self, now: float) -> None:
        """An event when the configuration in force changes (a switch at its t_apply), not
        only when a message announcing it arrives (a scenario announces all in advance)."""
        t = self.sim_time()
        for kind in KIND_NAMES:
            msg = self.active(kind, t)
            v = msg.version if msg is not None else None
            if v != self._in_force[kind]:
                self._in_force[kind] = v
                if msg is not None:
                    self.events.append(Event(now, f"t={msg.t_apply:.2f} {kind} now "
                                                  f"{_name(msg)} v{describe_version(v)}"))

    def on_config(self, msg, now: float) -> None:
        self._updates += 1
        kind = config_kind(msg).name
        store = self._stores[kind]
        if msg.version in store:
            return
        if config_problem(msg) is not None or (self.verify is not None and
                                               self.verify(msg) is not None):
            # no agent holds it: never shown as in force
            key = "dash:" + config_kind(msg).key  # counted like undecodable input
            self.rejected[key] = self.rejected.get(key, 0) + 1
            return
        if len(store) >= KEEP_PER_KIND and msg.version < min(store):
            return  # older than every version the agents still keep: long superseded
        store[msg.version] = msg
        if len(store) > KEEP_PER_KIND:
            # as each agent's book keeps them (scenarios/book.py): a dashboard left on a
            # fleet changed all day would look through every version ever sent each frame
            del store[min(store)]
        self.events.append(Event(now, f"{kind} v{describe_version(msg.version)} "
                                      f"{_name(msg)} at t={msg.t_apply:.2f}"))
        self._note_switches(now)

    # -- derived -------------------------------------------------------------------------
    def sim_time(self) -> float:
        if self.status is not None:
            return self.status.t
        return max((a.state.t for a in self.agents.values() if a.state), default=0.0)

    def active(self, kind: str, t: float | None = None) -> ConfigMessage | None:
        return active_at(self._stores[kind].values(), self.sim_time() if t is None else t)

    def formation_error(self, i: int) -> float:
        """|(p_i - delta_i) - mean_k(p_k - delta_k)|: this agent's part of the error."""
        return self.formation_errors().get(i, float("nan"))

    def formation_errors(self) -> dict[int, float]:
        """``formation_error`` of every agent in the formation, computed once per update."""
        if self._errors[0] == self._updates:
            return self._errors[1]
        form = self.active("formation")
        pts = {}
        for k, a in self.agents.items():
            if a.state is not None and form is not None and k in form.offsets:
                d = form.offsets[k]
                pts[k] = (a.state.pos[0] - d[0], a.state.pos[1] - d[1])
        out = {}
        if pts:
            cx = sum(p[0] for p in pts.values()) / len(pts)
            cy = sum(p[1] for p in pts.values()) / len(pts)
            out = {k: math.hypot(p[0] - cx, p[1] - cy) for k, p in pts.items()}
        self._errors = (self._updates, out)
        return out

    def row_topology(self, i: int) -> Topology | None:
        """The graph agent i's last state was computed on: the version it reports using,
        else the one in force at its sim time. The fleet's switch happens at one tick, but
        the states showing it arrive one by one (the view stream thins them), so judging a
        row by the newest graph would show a just-added edge as LOST until i's next view."""
        a = self.agents.get(i)
        if a is None or a.state is None:
            return self.active("topology")
        used = self.topologies.get(a.state.topology_version)
        return used if used is not None else self.active("topology", a.state.t)

    def row_in_neighbours(self, i: int) -> tuple[Topology | None, set[int]]:
        """(``row_topology(i)``, the agents i listens to in it)."""
        topo = self.row_topology(i)
        return topo, (self.in_neighbours(topo).get(i, set()) if topo else set())

    def link(self, j: int, i: int) -> tuple[float | None, float]:
        """(age of j's data as i used it last tick, recent loss rate) for edge j -> i."""
        a = self.agents.get(i)
        if a is None or a.state is None:
            return None, float("nan")
        u = a.state.neighbours.get(j)
        return (u.age if u is not None else None), a.link_loss(j)


def _name(msg: Topology | Formation | Reference | Faults) -> str:
    """What a configuration message is called in the event log."""
    return getattr(msg, "name", None) or getattr(msg, "kind", None) or \
        f"{len(getattr(msg, 'rules', []))} rules"
