"""``fleet dash``: attach to a running fleet (or a ``fleet replay``) and show it live.

It watches each agent's ``fleet/<id>/view`` (every 10th state: 10 per second, as many as
it draws) rather than the 100 Hz ``fleet/<id>/state``: on this 2-core machine zenoh costs
about 70 us of CPU per received message, so 10 agents' full streams alone would take 7 % of
a core. Without views (agents run with ``--view-every 0``, or an older recording) it falls
back to the state streams, thinned by zenoh. Subscriptions are ring channels drained at
each refresh (no callback per message). Its cost is measured in ``fleet bench``."""

from __future__ import annotations

import argparse
import queue
import sys
import time

import zenoh
from rich.console import Console
from rich.live import Live

from fleetform.bus import keys
from fleetform.bus.argtypes import count, nonneg, positive
from fleetform.bus.messages import CONFIG_KINDS, DecodeError, SimStatus, decode, own_state
from fleetform.bus.node import KeyRoutes, Stopper, fetch_configs
from fleetform.bus.session import add_zenoh_args, config_from_args, meeting_point
from fleetform.bus.signing import profile_verifier
from fleetform.tools.dash.model import Event, FleetModel
from fleetform.tools.dash.render import fleet_table, render, sim_line

FALLBACK_TICKS = 100  # sim ticks without a view (10 would be expected): take the states
REFETCH = 5.0  # s between asks for the configuration the fleet holds (a missed put)


class DashFeed:
    """Zenoh side of the dashboard: drains what arrived into a FleetModel."""

    def __init__(self, session: zenoh.Session, model: FleetModel, prefix: str = "",
                 full_states: bool = False) -> None:
        self.model = model
        self.prefix = prefix
        ring = zenoh.handlers.RingChannel
        self.states = session.declare_subscriber(prefix + keys.ALL_STATES, ring(20_000)) \
            if full_states else None
        self.views = None if full_states else \
            session.declare_subscriber(prefix + keys.ALL_VIEWS, ring(4096))
        self._viewed = False
        self._first_tick: int | None = None  # simd's tick when the dashboard first heard it
        self.status = session.declare_subscriber(prefix + keys.SIM_STATUS, ring(64))
        self.configs = {kind: session.declare_subscriber(prefix + kind.key, ring(256))
                        for kind in CONFIG_KINDS}
        self.alive_q: queue.SimpleQueue = queue.SimpleQueue()
        self.alive = session.liveliness().declare_subscriber(
            prefix + keys.AGENT_ALIVE, lambda s: self.alive_q.put(
                (keys.id_of(str(s.key_expr), prefix), s.kind == zenoh.SampleKind.PUT)),
            history=True)
        self.session = session
        self.routes = KeyRoutes(session)  # the state and view keys, each declared once
        self._fetched = 0.0

    def _fetch(self, now: float) -> None:
        """A live fleet: ask it what it already agreed on (as late-joining agents do)."""
        self._fetched = time.monotonic()
        for msgs in fetch_configs(self.session, timeout=0.3).values():
            for msg in msgs:
                self.model.on_config(msg, now)

    def _drain_states(self, sub: zenoh.Subscriber, now: float) -> int:
        m, n = self.model, 0
        while (s := sub.try_recv()) is not None:
            key = str(s.key_expr)
            self.routes.seen(key)
            st = own_state(key, s.payload.to_bytes(), self.prefix)
            if st is not None:
                m.on_state(st, now)
                n += 1
            else:  # garbage, or a state on a key not its agent's (fleet/3/view for agent 1)
                m.rejected["dash:" + key] = m.rejected.get("dash:" + key, 0) + 1
        return n

    def _maybe_fall_back(self, now: float) -> None:
        """Agents are up and simd's clock has moved on by FALLBACK_TICKS, but nothing came
        on the view keys: watch the full state streams instead, and say so."""
        m = self.model
        if m.status is None or not any(a.alive for a in m.agents.values()):
            self._first_tick = None
            return
        if self._first_tick is None:
            self._first_tick = m.status.tick
        elif m.status.tick - self._first_tick >= FALLBACK_TICKS:
            self.views.undeclare()
            self.views = None
            self.states = self.session.declare_subscriber(
                self.prefix + keys.ALL_STATES, zenoh.handlers.RingChannel(20_000))
            m.events.append(Event(now, "no fleet/<id>/view from the agents: watching their "
                                       "full state streams", "warn"))

    def drain(self, now: float) -> None:
        m = self.model
        # ask again now and then: a put this session missed (a command's session can put
        # before it has learned of this subscriber) is still held by every agent
        every = 2.0 if not m.topologies else REFETCH
        if not self.prefix and time.monotonic() - self._fetched > every:
            self._fetch(now)
        if self.views is not None:
            self._viewed |= self._drain_states(self.views, now) > 0
            if not self._viewed:
                self._maybe_fall_back(now)
        if self.states is not None:
            self._drain_states(self.states, now)
        while (s := self.status.try_recv()) is not None:
            try:
                m.on_status(decode(s.payload.to_bytes(), SimStatus), now)
            except DecodeError:
                pass
        for kind, sub in self.configs.items():
            while (s := sub.try_recv()) is not None:
                try:
                    m.on_config(decode(s.payload.to_bytes(), kind.type), now)
                except DecodeError:
                    pass
        while not self.alive_q.empty():
            i, alive = self.alive_q.get_nowait()
            if i is not None:
                m.on_alive(i, alive, now)


MAX_VIEWED = 64  # agents whose state stream is thinned for the dashboard


def viewer_config(args: argparse.Namespace, rate_hz: float) -> zenoh.Config:
    """The dashboard's session: should it watch full state streams, each is thinned to
    ``rate_hz`` by zenoh itself (ingress downsampling, one rule per key: a rule's rate is
    shared by every key it matches). That saves decoding and drawing, not zenoh's own
    receiving, which is why the view stream exists."""
    import json as _json
    conf = config_from_args(args, "viewer")
    if rate_hz > 0:
        rules = [{"key_expr": f"{args.prefix}fleet/{i}/state", "freq": rate_hz}
                 for i in range(MAX_VIEWED)]
        conf.insert_json5("downsampling", _json.dumps(
            [{"flows": ["ingress"], "messages": ["put"], "rules": rules}]))
    return conf


def add_parser(sub: argparse._SubParsersAction) -> None:
    d = sub.add_parser("dash", help="live terminal dashboard of a fleet (or a replay)",
                       description="A rich live dashboard: fleet table, link matrix, map, sim "
                                   "status, formation/reference/faults, events. Attaches to a "
                                   "running fleet or a 'fleet replay' (--prefix).")
    d.add_argument("--refresh", type=positive, default=10.0,
                   help="frames per second (default 10)")
    d.add_argument("--prefix", default="", help="watch keys under this prefix (a replay's)")
    d.add_argument("--full-states", action="store_true",
                   help="watch every agent's fleet/<id>/state instead of its 10 Hz "
                        "fleet/<id>/view (done by itself when agents publish no view)")
    d.add_argument("--state-rate", type=nonneg, default=20.0, metavar="HZ",
                   help="with full states: states per second taken from each agent (zenoh "
                        "downsampling; 0 = all; default 20)")
    d.add_argument("--plain", action="store_true",
                   help="no TTY needed: print a text table periodically")
    d.add_argument("--plain-every", type=positive, default=2.0, metavar="S",
                   help="seconds between plain reports (default 2)")
    d.add_argument("--duration", type=positive, default=None, help="stop after S seconds")
    d.add_argument("--svg", default=None, metavar="FILE.svg",
                   help="at the end, save the last frame as an SVG screenshot")
    d.add_argument("--width", type=count, default=130, help="SVG width in columns")
    d.add_argument("--height", type=count, default=38, help="SVG height in rows")
    add_zenoh_args(d)
    d.set_defaults(func=run_dash)


def run_dash(args: argparse.Namespace) -> int:
    console = Console(record=bool(args.svg))
    if not console.is_terminal and not args.plain and not args.svg:
        raise ValueError("fleet dash needs a terminal; use --plain for a periodic text "
                         "report instead")
    if args.refresh < 1:
        raise ValueError("--refresh must be at least 1 per second")
    stopper = Stopper()
    model = FleetModel(meeting_point(args), "replay " + args.prefix if args.prefix else "live",
                       verify=profile_verifier(args.secure))
    start = time.monotonic()
    with zenoh.open(viewer_config(args, args.state_rate)) as session:
        feed = DashFeed(session, model, args.prefix, full_states=args.full_states)
        period = 1.0 / args.refresh
        if args.plain or not console.is_terminal:
            last = 0.0
            while not stopper.stopped and not _expired(args, start):
                feed.drain(time.time())
                if time.monotonic() - last >= args.plain_every:
                    last = time.monotonic()
                    plain = Console(file=sys.stdout, width=120, color_system=None)
                    plain.print(sim_line(model, time.time()))
                    plain.print(fleet_table(model, time.time()))
                    sys.stdout.flush()
                time.sleep(period)
        else:
            with Live(render(model, time.time()), console=console, auto_refresh=False,
                      screen=not args.svg, transient=False) as live:
                while not stopper.stopped and not _expired(args, start):
                    t0 = time.monotonic()
                    feed.drain(time.time())
                    live.update(render(model, time.time()), refresh=True)
                    time.sleep(max(period - (time.monotonic() - t0), 0.0))
        if args.svg:
            snap = Console(record=True, width=args.width, height=args.height, file=_Null())
            snap.print(render(model, time.time()), height=args.height)
            snap.save_svg(args.svg, title="fleet dash")
            print(f"saved {args.svg}", file=sys.stderr)
    return 0


class _Null:
    def write(self, _s: str) -> int:
        return 0

    def flush(self) -> None:
        pass


def _expired(args: argparse.Namespace, start: float) -> bool:
    return args.duration is not None and time.monotonic() - start >= args.duration
