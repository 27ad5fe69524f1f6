"""``fleet formation / topology / reference / faults / scenario``: change a running fleet, and
know that it took.

Each command builds its configuration message(s) with the fleet's size, numbers them with
versions no other operator can pick (a counter above every version the fleet holds, and this
session's own 32-bit tag: ``bus.messages.make_version``), publishes them, and waits until
every live agent says through ``fleet/<id>/config`` that it holds them, publishing again
while one does not. It exits 0 with "applied by 3/3 agents", or 1 naming the agents that
did not confirm within ``--timeout``.
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from collections.abc import Callable, Iterator

import zenoh

from fleetform.bus import keys
from fleetform.bus.argtypes import burst, finite, nonneg, positive, probability, window
from fleetform.bus.faults import rule_problem
from fleetform.bus.messages import (
    STATUS_PERIOD,
    ConfigMessage,
    FaultRule,
    Faults,
    Formation,
    Reference,
    SimStatus,
    Topology,
    config_kind,
    describe_version,
    make_version,
    version_counter,
)
from fleetform.bus.node import HELD_QUIET, Stopper, fetch_configs, wait_linked
from fleetform.bus.session import add_zenoh_args, config_from_args, meeting_point
from fleetform.bus.signing import profile_signer, profile_verifier
from fleetform.control.reference import DEFAULTS as REFERENCE_DEFAULTS
from fleetform.control.reference import check_reference
from fleetform.scenarios.book import first_refusal
from fleetform.scenarios.scenario import Scenario, load, timeline
from fleetform.tools.client import FleetClient
from fleetform.tools.harness import Tokens, configs_held, configs_held_by_kind
from fleetform.topology.formations import FORMATIONS, formation_offsets
from fleetform.topology.graph import Graph
from fleetform.topology.named import TOPOLOGIES, named_topology, pinning

APPLY_LEAD = 0.1  # s of wall time between publishing a change and applying it
SETTLE = 3.0  # s at most to wait for every live agent to answer before picking versions
REPUBLISH = 0.5  # s between publications while an agent has not confirmed


# -- the common path -----------------------------------------------------------------------
class Change:
    """An open session on the fleet: what it holds, its size and time, and the versions
    this operator may use."""

    def __init__(self, session: zenoh.Session, args: argparse.Namespace) -> None:
        self.session = session
        self.args = args
        secure = getattr(args, "secure", None)
        self.client = FleetClient(session, profile_signer(secure))
        # secured: what the fleet answers counts only if the operator signed it (a forged
        # answer would otherwise move the versions, or make a change look superseded)
        self.verify = profile_verifier(secure)
        # --timeout bounds the whole command: finding the fleet, then the confirmations (a
        # command to no fleet said so after 7 s whatever --timeout was)
        self.deadline = time.monotonic() + args.timeout
        if not wait_linked(session, lambda: False, timeout=args.timeout):
            raise ValueError(f"cannot reach {meeting_point(args)} within {args.timeout:g} s: "
                             "is a fleet running? (fleet up), or check --connect")
        self._linked = time.monotonic()
        self.agents = Tokens(session, keys.AGENT_ALIVE)
        held = self._settle()
        self.known = fetch_configs(session, verify=self.verify)
        # this session's tag: distinct for two operators, or two commands at once
        self.operator = int(str(session.zid()), 16) & 0xFFFFFFFF
        # above every version anyone holds: one below would be stored and confirmed, and
        # never be in force (the newest version wins)
        counters = [version_counter(m.version) for ms in self.known.values() for m in ms]
        counters += [version_counter(v) for kinds in held.values() for vs in kinds.values()
                     for v in vs]
        self._counters = itertools.count(max(counters, default=0) + 1)

    def left(self) -> float:
        """s left of --timeout (never negative)."""
        return max(self.deadline - time.monotonic(), 0.0)

    def _settle(self, timeout: float = SETTLE) -> dict[int, dict[str, set[int]]]:
        """Wait until every live agent answers for what it holds (a fresh session learns
        the agents' queryables a moment after it links; a query sent before reaches no
        one). Returns what they hold; early when no agent is there (no token heard
        ``HELD_QUIET`` s after linking: a fresh query reaches no one for a moment, and an
        answer under load is now and then empty)."""
        deadline = min(time.monotonic() + timeout, self.deadline)
        while True:
            held = configs_held_by_kind(self.session, timeout=0.3)
            live = self.agents.ids()
            # and until this session has heard every agent's token: under load it had heard
            # two of three, and the command confirmed "2/2"
            if (live and live <= held.keys() and self.agents.heard_all()) \
                    or time.monotonic() >= deadline:
                return held
            if not live and not held and time.monotonic() - self._linked >= HELD_QUIET \
                    and self.agents.heard_all():
                return held
            time.sleep(0.05)

    def superseding(self, msgs: list[ConfigMessage]) -> dict[str, int]:
        """Per kind of ``msgs`` that will never be in force: the version the fleet holds
        that wins instead (newer and applying no later than ours: another operator's change
        at the same moment, or ours picked from stale knowledge)."""
        mine: dict[str, ConfigMessage] = {}
        for m in msgs:  # a timeline: its first message of a kind is the one to check
            mine.setdefault(config_kind(m).name, m)
        own = {m.version for m in msgs}
        out: dict[str, int] = {}
        for kind, held in fetch_configs(self.session, list(mine), timeout=0.5,
                                        verify=self.verify).items():
            ours = mine[kind]
            winners = [m.version for m in held if m.version not in own
                       and m.version > ours.version and m.t_apply <= ours.t_apply]
            if winners:
                out[kind] = max(winners)
        return out

    def versions(self) -> Iterator[int]:
        """Fresh versions, in order (each above every version known)."""
        return (make_version(c, self.operator) for c in self._counters)

    def fleet_size(self) -> int:
        if self.known.get("topology"):
            return self.known["topology"][-1].n
        st = self.client.wait_status(min(3.0, self.left()))
        if st is None:
            raise ValueError(f"no fleet answers at {meeting_point(self.args)} (no sim/status, "
                             "no topology): is one running? (fleet up)")
        return len(st.vehicles)

    def t_apply(self) -> float:
        if self.args.at is not None:
            # a fresh session hears its first sim/status a moment after it links (a status
            # every STATUS_PERIOD); none within a second: no simd to compare with
            note = past_note(self.args.at, self.client.wait_status(min(1.0, self.left())))
            if note:
                print(f"fleet: {note}", file=sys.stderr)
            return self.args.at
        return apply_time(self.client.fleet_status(max(min(3.0, self.left()), 0.5)),
                          time.time_ns())

    def publish_confirmed(self, msgs: list[ConfigMessage]) -> tuple[set[int], set[int]]:
        """Publish until every live agent holds every message: (confirmed, not confirmed)."""
        want = {m.version for m in msgs}
        stopper = Stopper()
        # what finding the fleet left of --timeout, but one round of asking at least
        deadline = max(self.deadline, time.monotonic() + REPUBLISH)
        while True:
            self.client.publish(msgs)
            end = min(time.monotonic() + REPUBLISH, deadline)
            while True:
                held = configs_held(self.session, timeout=0.3)
                live = self.agents.ids()
                ok = {i for i in live if want <= held.get(i, set())}
                if live and ok == live:
                    # once more: a subscriber this session learned of after its first put
                    # (a dashboard, a recorder) gets it too (the agents ignore a repeat)
                    self.client.publish(msgs)
                    return ok, set()
                if stopper.stopped or time.monotonic() >= end:
                    break
                time.sleep(0.05)
            if stopper.stopped or time.monotonic() >= deadline:
                return ok, live - ok


def apply_time(status: SimStatus, now_ns: int, lead: float = APPLY_LEAD) -> float:
    """The sim time ``lead`` s of wall time from now, at the fleet's speed: when a change
    published now has reached every agent. ``status`` is up to ``STATUS_PERIOD`` old, and a
    lockstep fleet at 20x flies two sim seconds in that time, so its ``t`` alone would name a
    moment already past when the change arrives (and the agents would switch on arrival, not
    at the tick printed). A paused or slow clock counts as real time: the lead is never less
    than ``lead`` s of sim time."""
    speed = max(status.rtf, 1.0)
    age = min(max((now_ns - status.stamp) / 1e9, 0.0), STATUS_PERIOD)
    return status.t + speed * (age + lead)


def past_note(at: float, status: SimStatus | None) -> str | None:
    """What to tell an operator whose ``--at`` is already behind the fleet's clock (None
    if it is not, or no sim/status was heard): such a change is in force as soon as an
    agent holds it, not at the t the command prints."""
    if status is None or at >= status.t:
        return None
    return (f"--at {at:g} is already past (the fleet is at t={status.t:.2f} s): each agent "
            "switches as soon as it holds the change")


def not_live_note(n: int, answered: set[int]) -> str | None:
    """What to tell an operator whose change reached fewer agents than the fleet has (None
    when every one of its ``n`` was live): the agents not live then are named, and told how
    they catch up, so "applied by 4/4" on a fleet of 6 is not read as all of it."""
    absent = sorted(set(range(n)) - answered)
    if not absent or not answered:  # none live: the report says so
        return None
    who = ", ".join(str(i) for i in absent[:10]) + (" ..." if len(absent) > 10 else "")
    return (f"{len(absent)} of the fleet's {n} agents were not live ({who}): each takes the "
            "fleet's configuration from the running agents when it starts")


def _report(msgs: list[ConfigMessage], ok: set[int], missing: set[int]) -> int:
    what = ", ".join(f"{config_kind(m).name} v{describe_version(m.version)}" for m in msgs[:4])
    if len(msgs) > 4:
        what += f" and {len(msgs) - 4} more"
    t_apply = min(m.t_apply for m in msgs)
    total = len(ok) + len(missing)
    if missing or not ok:
        who = ", ".join(str(i) for i in sorted(missing)) or "any agent (none is running)"
        print(f"{what}: applied by {len(ok)}/{total} agents; not confirmed by {who}")
        return 1
    print(f"{what}: applied by {len(ok)}/{total} agents (applies at t={t_apply:.2f} s)")
    return 0


def _tell_not_live(n: int, answered: set[int]) -> None:
    note = not_live_note(n, answered)
    if note:
        print(f"fleet: {note}", file=sys.stderr)


def refuse_unsound(msgs: list[ConfigMessage]) -> list[ConfigMessage]:
    """``msgs`` if every agent would take them; else a one-line ValueError saying why. An
    agent refuses what its decoder does not admit (docs/wire.md bounds every field) or what
    cannot be flown; published anyway, the change would only time out unconfirmed."""
    refused = first_refusal(msgs)
    if refused is not None:
        m, why = refused
        raise ValueError(f"the agents would refuse this {config_kind(m).name}: {why}")
    return msgs


def _change(args: argparse.Namespace,
            build: Callable[[Change, int, float], list[ConfigMessage]]) -> int:
    """Open a session, build the messages for the fleet's size, publish them confirmed."""
    with zenoh.open(config_from_args(args, "operator")) as session:
        ch = Change(session, args)
        n = ch.fleet_size()
        msgs = refuse_unsound(build(ch, n, ch.t_apply()))
        ok, missing = ch.publish_confirmed(msgs)
        rc = _report(msgs, ok, missing)
        _tell_not_live(n, ok | missing)
        newer = ch.superseding(msgs)
        for kind, version in sorted(newer.items()):
            print(f"{kind}: not in force: the agents hold a newer version "
                  f"v{describe_version(version)} (another operator's change?)")
        return 1 if newer else rc


# -- the commands --------------------------------------------------------------------------
def cmd_formation(args: argparse.Namespace) -> int:
    if args.name not in FORMATIONS:
        raise ValueError(f"unknown formation {args.name!r} (known: {', '.join(FORMATIONS)})")

    def build(ch: Change, n: int, t_apply: float) -> list[ConfigMessage]:
        offsets = formation_offsets(args.name, n, args.spacing)
        alt = args.altitude
        if alt is None:
            alt = ch.known["formation"][-1].altitude if ch.known.get("formation") else 1.0
        return [Formation(seq=0, t=t_apply, stamp=0, version=next(ch.versions()),
                          name=args.name, offsets=offsets, altitude=alt, t_apply=t_apply)]
    return _change(args, build)


def cmd_topology(args: argparse.Namespace) -> int:
    if not args.edges and args.name not in TOPOLOGIES:
        raise ValueError(f"unknown topology {args.name!r} (known: {', '.join(TOPOLOGIES)}; "
                         "or --edges)")
    edges = _parse_edges(args.edges) if args.edges else None  # refused before connecting

    def build(ch: Change, n: int, t_apply: float) -> list[ConfigMessage]:
        pins = pinning(_pin_arg(args.pin), n)
        if edges is not None:
            g = Graph.build(n, edges, pins)
        else:
            g = named_topology(args.name, n, pins)
        return [Topology(seq=0, t=t_apply, stamp=0, version=next(ch.versions()),
                         name=args.name, n=n, edges=list(g.edges), pinned=dict(g.pinned),
                         t_apply=t_apply)]
    return _change(args, build)


def cmd_reference(args: argparse.Namespace) -> int:
    params: dict[str, float] = {}
    for item in args.params:
        k, sep, v = item.partition("=")
        try:
            params[k] = float(v)
        except ValueError:
            raise ValueError(f"reference parameter must be NAME=NUMBER, got {item!r}") from None
        if not sep:
            raise ValueError(f"reference parameter must be NAME=NUMBER, got {item!r}")
    check_reference(args.kind, params)

    def build(ch: Change, n: int, t_apply: float) -> list[ConfigMessage]:
        full = check_reference(args.kind, params)
        if args.kind != "hold" and "t0" not in params:
            full["t0"] = t_apply
        return [Reference(seq=0, t=t_apply, stamp=0, version=next(ch.versions()),
                          kind=args.kind, params=full, t_apply=t_apply)]
    return _change(args, build)


def cmd_faults(args: argparse.Namespace) -> int:
    """Set or clear link-fault rules on a running fleet (a new fleet/faults version)."""
    def build(ch: Change, n: int, t_apply: float) -> list[ConfigMessage]:
        current = ch.known.get("faults", [])
        rules = list(current[-1].rules) if current and args.action == "set" and not \
            args.replace else []
        seed = current[-1].seed if current else 0
        if args.action == "set":
            enter, leave, bloss = args.burst or (0.0, 1.0, 1.0)
            rule = FaultRule(link=args.link, src=args.src, dst=args.dst, loss=args.loss,
                             burst_enter=enter, burst_leave=leave, burst_loss=bloss,
                             delay_ms=args.delay, jitter_ms=args.jitter,
                             duplicate=args.duplicate, outages=args.outage or [])
            why = rule_problem(rule, n)
            if why:
                raise ValueError(f"this rule would match no link: {why}")
            rules.append(rule)
        if args.seed is not None:
            seed = args.seed
        return [Faults(seq=0, t=t_apply, stamp=0, version=next(ch.versions()), rules=rules,
                       seed=seed, t_apply=t_apply)]
    return _change(args, build)


def cmd_scenario(args: argparse.Namespace) -> int:
    """Drive a running fleet through a scenario's timeline, starting a moment from now."""
    sc: Scenario = load(args.scenario)

    def build(ch: Change, n: int, t_apply: float) -> list[ConfigMessage]:
        return timeline(sc, n, t0=t_apply, versions=ch.versions())

    with zenoh.open(config_from_args(args, "operator")) as session:
        ch = Change(session, args)
        n = sc.n_agents(args.n if args.n is not None else ch.fleet_size())
        msgs = build(ch, n, ch.t_apply())  # timeline refused the unsound
        t0 = min(m.t_apply for m in msgs)
        ok, missing = ch.publish_confirmed(msgs)
        rc = _report(msgs, ok, missing)
        _tell_not_live(n, ok | missing)
        print(f"scenario {sc.name}: {len(msgs)} changes, t={t0:.2f} .. {t0 + sc.duration:.2f} s")
        if rc or args.no_wait:
            return rc
        stopper = Stopper()
        while not stopper.stopped and ch.client.sim_time() < t0 + sc.duration:
            time.sleep(0.2)
        return 130 if stopper.stopped else 0


def _pin_arg(pin: str):
    if pin in ("leader", "all", "none"):
        return pin
    out = {}
    for part in pin.split(","):
        k, _, v = part.partition("=")
        try:
            out[int(k)] = float(v or 1.0)
        except ValueError:
            raise ValueError(f"--pin takes leader, all, none or ID[=B],...; got {pin!r}") from None
    return out


def _parse_edges(text: str) -> list[tuple[int, int]]:
    """'1>0,2>1,0>2' (j>i: i listens to j)."""
    edges = []
    for part in text.split(","):
        j, sep, i = part.partition(">")
        j, i = j.strip(), i.strip()
        if not sep or not (j + i).isascii() or not j.isdigit() or not i.isdigit():
            raise ValueError(f"--edges takes J>I,... (i listens to j); bad part {part!r}")
        edges.append((int(j), int(i)))
    return edges


# -- parsers -------------------------------------------------------------------------------
def _confirm_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--timeout", type=positive, default=10.0, metavar="S",
                   help="s this command waits in all, to reach the fleet and for every "
                        "live agent to confirm (default 10); exit 1 naming those that did "
                        "not")
    add_zenoh_args(p)


def add_parsers(sub: argparse._SubParsersAction) -> None:
    def change_parser(name: str, help_: str) -> argparse.ArgumentParser:
        c = sub.add_parser(name, help=help_, description=help_ + ". Applies on the same sim "
                           "tick in every agent: --at T, or a moment after now. Waits until "
                           "every live agent holds it.")
        c.add_argument("--at", type=finite, default=None, metavar="T",
                       help="sim time at which it applies (default: 0.1 s of wall time "
                            "from now, at the fleet's speed)")
        _confirm_args(c)
        return c

    f = change_parser("formation", "change the running fleet's formation")
    f.add_argument("name", help=f"one of: {', '.join(FORMATIONS)}")
    f.add_argument("--spacing", type=positive, default=1.0, help="m between agents (default 1)")
    f.add_argument("--altitude", type=nonneg, default=None, help="m (default: keep)")
    f.set_defaults(func=cmd_formation)

    t = change_parser("topology", "change the running fleet's communication graph")
    t.add_argument("name", help=f"one of: {', '.join(TOPOLOGIES)} (or a label with --edges)")
    t.add_argument("--pin", default="leader",
                   help="who sees the reference: leader (agent 0), all, none, or ID[=B],...")
    t.add_argument("--edges", default=None, metavar="J>I,...",
                   help="explicit directed edges instead of a named graph")
    t.set_defaults(func=cmd_topology)

    rf = change_parser("reference", "change the leader's reference trajectory")
    rf.add_argument("kind", choices=list(REFERENCE_DEFAULTS),
                    help="; ".join(f"{k}: {', '.join(v)}" for k, v in REFERENCE_DEFAULTS.items()))
    rf.add_argument("params", nargs="*", metavar="NAME=VALUE",
                    help="parameters, e.g. radius=2 period=20 (t0 defaults to when it applies)")
    rf.set_defaults(func=cmd_reference)

    fl = sub.add_parser("faults", help="inject link faults into a running fleet",
                        description="Set (added to the active rules, or --replace) or clear "
                                    "link-fault rules. Links: state (agent J -> agent I), "
                                    "sensor (simd -> agent I), cmd (agent J -> simd).")
    fls = fl.add_subparsers(dest="action", required=True, metavar="ACTION")
    fs = fls.add_parser("set", help="add a fault rule")
    fs.add_argument("--from", dest="src", type=int, default=None, metavar="J",
                    help="sending agent (default: any)")
    fs.add_argument("--to", dest="dst", type=int, default=None, metavar="I",
                    help="receiving agent (default: any)")
    fs.add_argument("--link", choices=["state", "sensor", "cmd"], default="state")
    fs.add_argument("--loss", type=probability, default=0.0, metavar="P")
    fs.add_argument("--burst", type=burst, default=None, metavar="ENTER:LEAVE[:LOSS]",
                    help="Gilbert-Elliott burst loss: P(good->bad), P(bad->good), loss when bad")
    fs.add_argument("--delay", type=nonneg, default=0.0, metavar="MS")
    fs.add_argument("--jitter", type=nonneg, default=0.0, metavar="MS")
    fs.add_argument("--duplicate", type=probability, default=0.0, metavar="P")
    fs.add_argument("--outage", type=window, action="append", metavar="T0:T1",
                    help="lose everything between these sim times (repeatable)")
    fs.add_argument("--replace", action="store_true", help="drop the rules active so far")
    fs.add_argument("--seed", type=int, default=None, help="seed of every random draw")
    fs.add_argument("--at", type=finite, default=None, metavar="T")
    _confirm_args(fs)
    fc = fls.add_parser("clear", help="remove every fault rule")
    fc.add_argument("--seed", type=int, default=None)
    fc.add_argument("--at", type=finite, default=None, metavar="T")
    _confirm_args(fc)
    fl.set_defaults(func=cmd_faults)

    s = sub.add_parser("scenario", help="drive a running fleet through a scenario",
                       description="Publish a scenario's timeline to a running fleet, starting "
                                   "a moment from now, wait until every live agent holds it, "
                                   "then until it has been flown.")
    s.add_argument("scenario", metavar="NAME|FILE")
    s.add_argument("-n", type=int, default=None, help="fleet size (default: the fleet's)")
    s.add_argument("--no-wait", action="store_true",
                   help="return once every agent holds it, not after it was flown")
    s.set_defaults(at=None)
    _confirm_args(s)
    s.set_defaults(func=cmd_scenario)
