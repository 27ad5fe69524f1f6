"""``agentd --id K`` (one agent) or ``agentd --id 0-49`` (a host of many): agents as a process.

Each agent stays its own node on the bus, as if it flew on its own vehicle: its own
``fleet/K/state`` and ``fleet/K/view``, its own liveliness token, configuration book and
``fleet/K/config`` queryable, its own subscriptions exactly per its in-neighbours, and the
link-fault layer on every incoming link. What a host shares is the transport: one Zenoh
session, one sensor message and one command message per tick for all its agents
(``fleet/<ids>/sensor``, ``fleet/<ids>/cmd``; a lone agent keeps ``fleet/K/sensor`` and
``fleet/K/cmd``), and in-process delivery of a hosted neighbour's state (through the link
layer, never around it).

Receive (sensor) -> for each agent: neighbours' states, ``AgentCore.step`` -> publish the
commands, then the states (in realtime shortly before the next sensor is due:
agentd/pacing.py). The tick runs on the thread that receives the sensor (a blocking
receive on a Zenoh FIFO, no hand-off to another thread); configuration and liveliness arrive
in Zenoh callbacks, which only decode, validate and record under the host's lock.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import msgspec
import zenoh

from fleetform.agentd.core import AgentCore
from fleetform.agentd.neighbours import NeighbourTracker
from fleetform.agentd.pacing import StatePacing
from fleetform.bus import keys
from fleetform.bus.argtypes import positive
from fleetform.bus.messages import (
    CONFIG_KINDS,
    Command,
    CommandBatch,
    ConfigHeld,
    ConfigMessage,
    DecodeError,
    Sensor,
    SensorBatch,
    State,
    VehicleSnapshot,
    decode,
    encode,
)
from fleetform.bus.node import (
    Claims,
    Inbox,
    Rejects,
    Stopper,
    TransmitBatching,
    cli_main,
    decode_config,
    fetch_configs,
    held_elsewhere,
    let_transport_send,
    linked,
    serve_configs,
    setup_logging,
    wait_linked,
)
from fleetform.bus.session import add_zenoh_args, config_from_args, meeting_point
from fleetform.bus.signing import profile_verifier
from fleetform.control.backstepping import options_from
from fleetform.control.contract import load_controller
from fleetform.control.controllers import BacksteppingConsensus
from fleetform.control.vehicle import VehicleParams

LOCKSTEP_WAIT = 3.0  # s of wall time to wait for a live neighbour's previous-tick state
# (a dead one leaves the live set within ms; one that missed a tick is not waited for again)
RING = 64  # neighbour states zenoh buffers per neighbour between two ticks
CMD_CHUNK = 16  # realtime: a host sends its commands in messages of at most this many agents
REFETCH = 0.25  # s between asks for configuration the fleet has and this host lacks
REFETCH_JOIN = 2.5  # s a stopping host waits for an ask under way (4 kinds, 0.5 s each)


def identity(ids: tuple[int, ...]) -> str:
    """The role of an agentd under ``--secure``: agent-3, or agents-0-49 for a host (whose
    rules name exactly its agents' keys)."""
    return f"agent-{ids[0]}" if len(ids) == 1 else f"agents-{keys.ids_spec(ids)}"


@dataclass
class AgentSettings:
    """What ``agentd`` runs with, from its command line."""

    ids: tuple[int, ...]
    control_hz: float
    controller: type  # the controller class (control/contract.py)
    options: dict  # its options (--gains files, --gain NAME=VALUE)
    view_every: int
    log_level: str
    zenoh: zenoh.Config
    meeting: str
    # a secured fleet's check of the operator's signature (bus/signing.py), else None
    verify_config: Callable[[ConfigMessage], str | None] | None = None

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> AgentSettings:
        ids = tuple(keys.parse_ids(args.id))
        if args.view_every < 0:
            raise ValueError(f"--view-every must be >= 0, got {args.view_every}")
        controller = load_controller(args.controller) if args.controller else \
            BacksteppingConsensus
        options = options_from(args.gains, args.gain)
        try:  # built once here, so bad options are one line at start, not a crash later
            controller(ids[0], VehicleParams(), args.control_hz, dict(options))
        except ValueError as exc:
            raise ValueError(str(exc)) from None
        except Exception as exc:  # noqa: BLE001 - a user's controller may fail in any way
            raise ValueError(f"controller {controller.__name__} cannot be built: "
                             f"{type(exc).__name__}: {exc}") from None
        zconf = config_from_args(args, identity(ids))  # checks the profile first
        return cls(ids=ids, control_hz=args.control_hz, controller=controller,
                   options=options, view_every=args.view_every,
                   log_level=args.log_level, zenoh=zconf, meeting=meeting_point(args),
                   verify_config=profile_verifier(args.secure))


class AgentNode:
    """One hosted agent: its core, what it knows of its neighbours, and its own keys."""

    def __init__(self, agent_id: int, cfg: AgentSettings, host: Host) -> None:
        self.id = agent_id
        self.host = host
        self.core = AgentCore(agent_id, control_hz=cfg.control_hz, controller=cfg.controller,
                              options=cfg.options)
        self.core.book.verify = cfg.verify_config
        self._errors_told = 0
        self.neighbours = NeighbourTracker(agent_id, cfg.control_hz)
        self.remote: dict[int, zenoh.Subscriber] = {}  # in-neighbours heard over zenoh
        self.local: set[int] = set()  # in-neighbours hosted here (delivered in-process)
        self.handed: list[State] = []  # their states of the last tick, not yet taken
        self._subs_key: tuple | None = None
        self.last_sensor_seq = 0
        self.last_sensor: Sensor | None = None  # for a restarted simd (fleet/<id>/vehicle)
        self.last_u: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        self._view_seq = 0
        self._held_seq = 0
        self._last_tick_wall: float | None = None
        self._tick_wall = 0.0  # wall clock of the last decide (perf_counter)
        self._period: float | None = None
        self._period_var = 0.0

    # -- zenoh entities of this agent -----------------------------------------------------
    def declare(self, sess: zenoh.Session) -> None:
        # BLOCK: a state is never lost to congestion (seq stays contiguous for recorders);
        # every fleetform subscriber drains into a channel, so none makes this wait long.
        # REAL_TIME, as the commands: a tick's command and states to the same subscriber
        # (a recorder) then share one of Zenoh's batches, one write instead of two (lockstep
        # N = 3 faster in 8 of 8 pairs, docs/architecture.md, "Threads"). Commands still
        # leave first: a host puts them all before it builds any state.
        self.pub_state = sess.declare_publisher(
            keys.state(self.id), priority=zenoh.Priority.REAL_TIME,
            congestion_control=zenoh.CongestionControl.BLOCK)
        # the view stream is a convenience copy: it yields to everything else and is
        # dropped rather than ever holding up the control loop
        self.pub_view = sess.declare_publisher(
            keys.view(self.id), priority=zenoh.Priority.DATA_LOW,
            congestion_control=zenoh.CongestionControl.DROP)

    def declare_answers(self, sess: zenoh.Session) -> None:
        """Its queryables, which answer for its id: once the process holds it."""
        self.held = sess.declare_queryable(keys.config_held(self.id), self._on_held)
        self.snapshot = sess.declare_queryable(keys.vehicle(self.id), self._on_vehicle)

    def declare_token(self, sess: zenoh.Session) -> None:
        # the token says "ready": a lockstep simd waits for every agent's token before tick
        # 0, so it must not come before the link and the configuration are there
        self.token = sess.liveliness().declare_token(keys.agent_alive(self.id))

    def _on_held(self, query: zenoh.Query) -> None:
        """Which configuration versions this agent holds (fleet/<id>/config)."""
        with self.host.lock:
            held = {k: [m.version for m in ms] for k, ms in self.core.book.messages.items()}
            self._held_seq += 1
            msg = ConfigHeld(seq=self._held_seq, t=self.host.t, stamp=time.time_ns(),
                             id=self.id, versions=held)
        try:
            query.reply(keys.config_held(self.id), encode(msg))
        except zenoh.ZError:
            pass  # the asker is gone

    def _on_vehicle(self, query: zenoh.Query) -> None:
        """Its vehicle as last sensed and the inputs it last sent (fleet/<id>/vehicle): what
        a restarted simd continues from. Nothing before the first sensor."""
        with self.host.lock:
            s, u = self.last_sensor, self.last_u
            self._held_seq += 1
            seq = self._held_seq
        if s is None:
            return
        snap = VehicleSnapshot(seq=seq, t=s.t, stamp=time.time_ns(), id=self.id, tick=s.tick,
                               pos=s.pos, vel=s.vel, att=s.att, rate=s.rate, landed=s.landed,
                               u=u)
        try:
            query.reply(keys.vehicle(self.id), encode(snap))
        except zenoh.ZError:
            pass

    # -- neighbours ----------------------------------------------------------------------
    def sync_subscriptions(self, t: float) -> None:
        """Listen to j exactly when an edge j -> self (active or pending) exists: a hosted
        j in-process, any other over zenoh (caller holds the host's lock)."""
        key = (self.core.book.changes, self.core.book.active("topology", t))
        if key == self._subs_key:
            return  # recomputed only when the book changed or a pending topology applied
        self._subs_key = key
        wanted = self.core.book.wanted_neighbours(self.id, t)
        hosted = self.host.nodes.keys()
        now = time.monotonic()
        for j in sorted(wanted - set(self.remote) - self.local):
            if j in hosted:
                self.local.add(j)
                self.host.listeners.setdefault(j, set()).add(self.id)
            else:
                self.remote[j] = self.host.session.declare_subscriber(
                    keys.state(j), zenoh.handlers.RingChannel(RING))
                self.neighbours.subscribed(j, now)
            self.host.log.info("agent %d listening to agent %d%s", self.id, j,
                               " (same host)" if j in hosted else "")
        for j in sorted((set(self.remote) | self.local) - wanted):
            if j in self.remote:
                self.remote.pop(j).undeclare()
            self.local.discard(j)
            self.host.listeners.get(j, set()).discard(self.id)
            self.neighbours.unsubscribed(j)
            self.host.log.info("agent %d stopped listening to agent %d", self.id, j)

    def drain(self) -> None:
        """Move what arrived since the last drain into the tracker (lock held): hosted
        neighbours' states handed over, and what the remote neighbours' channels hold.

        Neighbour states wait in zenoh's ring channels, not Python callbacks: a callback costs
        a thread wake-up per message, and that, not the control law, bounds lockstep speed."""
        rejects = self.host.rejects
        for st in self.handed:
            if st.id in self.local:
                why = self.neighbours.receive(st)
                if why:
                    rejects.reject(keys.state(st.id), why)
        self.handed.clear()
        for j, sub in self.remote.items():
            while (sample := sub.try_recv()) is not None:
                key = str(sample.key_expr)
                try:
                    st = decode(sample.payload.to_bytes(), State)
                except DecodeError as exc:
                    rejects.reject(key, str(exc))
                    continue
                why = f"state of id {st.id} on {key}" if st.id != j else \
                    self.neighbours.receive(st)
                if why:
                    rejects.reject(key, why)

    def hand(self, st: State) -> None:
        """A hosted in-neighbour's state, handed over in-process; it enters the link layer
        at the next drain, as a remote one would (lock held)."""
        if st.id in self.local:
            self.handed.append(st)

    # -- the step ------------------------------------------------------------------------
    def loop_timing(self, now: float) -> tuple[float, float]:
        """EWMA of the loop period and its variance (wall clock ``now`` of this tick's
        step), as (Hz, jitter ms)."""
        last, self._last_tick_wall = self._last_tick_wall, now
        if last is None:
            return 0.0, 0.0
        dt = now - last
        if self._period is None:
            self._period, self._period_var = dt, 0.0
        else:
            d = dt - self._period
            self._period += 0.05 * d
            self._period_var = 0.95 * (self._period_var + 0.05 * d * d)
        return min(1.0 / max(self._period, 1e-6), 1e6), min(self._period_var ** 0.5 * 1e3, 1e6)

    def decide(self, s: Sensor, stamp: int) -> Command:
        """Tick ``s.tick`` of this agent: its command (lock held; neighbours already
        drained). ``report`` gives the tick's state once the host's commands are out."""
        self._tick_wall = time.perf_counter()
        view = self.neighbours.view(s.t, self.core.book.active("faults", s.t))
        cmd = self.core.decide(s, view, stamp=stamp)
        self.last_sensor, self.last_u = s, cmd.u
        return cmd

    def report(self) -> State:
        """The state of the tick ``decide`` computed, with this node's link and loop
        figures (lock held)."""
        loop_hz, jitter_ms = self.loop_timing(self._tick_wall)
        st = self.core.report()
        s = self.last_sensor
        errors = self.core.controller_errors
        if errors > self._errors_told and (errors == 1 or errors >= 10 * self._errors_told):
            # 1, 10, 100, ... failures: told, not flooding; State.controller_errors counts
            self.host.log.warning("agent %d: its controller failed %d time(s), the last at "
                                  "t=%.2f (%s): flying a level hover on those ticks", self.id,
                                  errors, s.t, self.core.info.error)
            self._errors_told = errors
        if self.host.rejects.counts:
            st.rejected = self.host.rejects.as_dict()
        st.lost = self.neighbours.lost()
        st.loop_hz, st.loop_jitter_ms = loop_hz, jitter_ms
        return st

    def publish(self, st: State, view_every: int) -> None:
        self.pub_state.put(encode(st))
        if view_every and st.tick % view_every == 0:
            # by tick, not wall time, so lockstep recordings stay the same run after run
            self._view_seq += 1
            self.pub_view.put(encode(msgspec.structs.replace(st, seq=self._view_seq)))


class Host:
    """The process: one session, its agents, the sensor it receives and the commands it
    sends. Every zenoh entity is declared in ``_declare``; ``run`` is its loop."""

    def __init__(self, session: zenoh.Session, cfg: AgentSettings, stopper: Stopper) -> None:
        self.cfg = cfg
        self.session = session
        self.stopper = stopper
        self.ids = cfg.ids
        self.single = len(cfg.ids) == 1
        name = f"agentd[{keys.ids_spec(cfg.ids)}]"
        self.log = setup_logging(name, cfg.log_level)
        self.lock = threading.Condition()
        self.rejects = Rejects(self.log)
        self.nodes = {i: AgentNode(i, cfg, self) for i in cfg.ids}
        self.listeners: dict[int, set[int]] = {}  # hosted agent -> hosted agents hearing it
        self.simd_live = False
        self.t = 0.0  # sim time of the last tick
        self._cmd_seq = 0
        self._last_batch_seq = 0
        self._subs_key: tuple | None = None  # the hosted books' state at the last sync
        self.claims: Claims | None = None  # declared once linked (run)
        self.tx_batching = TransmitBatching()
        self.pacing = StatePacing(1.0 / cfg.control_hz)

    # -- zenoh entities ------------------------------------------------------------------
    def _declare(self) -> None:
        """Everything but what listens and answers for the agents' ids (``_declare_role``)."""
        sess = self.session
        self.inbox: Inbox | None = None
        self._subs = [
            *[sess.declare_subscriber(k.key, self._on_config) for k in CONFIG_KINDS],
            sess.liveliness().declare_subscriber(keys.AGENT_ALIVE, self._on_alive, history=True),
            sess.liveliness().declare_subscriber(keys.SIMD_ALIVE, self._on_alive, history=True),
        ]
        self._queryables = serve_configs(sess, self._known)
        cmd_key = keys.cmd(self.ids[0]) if self.single else keys.host_cmd(self.ids)
        # not express: measured, lockstep N = 3 ran 13 % faster with the same realtime
        # latency (docs/architecture.md, "Threads")
        self.pub_cmd = sess.declare_publisher(cmd_key, priority=zenoh.Priority.REAL_TIME,
                                              congestion_control=zenoh.CongestionControl.BLOCK)
        for node in self.nodes.values():
            node.declare(sess)

    def _declare_role(self) -> None:
        """What listens and answers for the agents' ids, once this process holds them: the
        sensor subscription and each agent's queryables (``fleet/<id>/config``,
        ``fleet/<id>/vehicle``; a second agentd of a flying id answered for it while it
        checked). The subscription is a FIFO that the loop drains, and a full one holds up
        simd (its puts block, as Zenoh delivers every message): a second agentd declared
        it at start-up, took nothing from it while it checked, and stalled the fleet's
        lockstep, its own check too (its receive thread blocked behind the sensors).
        Before the tokens: simd waits for the subscription of every agent it sees."""
        sensor_key = keys.sensor(self.ids[0]) if self.single else keys.host_sensor(self.ids)
        self.inbox = Inbox(self.session, sensor_key, wake_every=0.1, size=1024)
        for node in self.nodes.values():
            node.declare_answers(self.session)

    def _declare_tokens(self) -> None:
        if not self.single:
            # before the agents' own tokens: simd then knows to batch their sensors
            self.host_token = self.session.liveliness().declare_token(
                keys.host_alive(self.ids))
        for node in self.nodes.values():
            node.declare_token(self.session)

    # -- callbacks (zenoh threads): decode, validate, record -----------------------------
    def _on_config(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        kind = key.rsplit("/", 1)[-1]
        try:
            msg = decode_config(kind, sample.payload.to_bytes())
        except (DecodeError, KeyError) as exc:
            return self.rejects.reject(key, str(exc))
        if self._add_config(msg, key):
            self.log.info("%s version %d received (applies at t=%.2f)", kind, msg.version,
                          msg.t_apply)

    def _add_config(self, msg: ConfigMessage, key: str | None = None) -> bool:
        """Into every hosted agent's own book; True if one of them did not know it."""
        with self.lock:
            before = sum(n.core.book.changes for n in self.nodes.values())
            whys = {n.core.book.add(msg) for n in self.nodes.values()} - {None}
            new = sum(n.core.book.changes for n in self.nodes.values()) > before
        for why in whys:
            self.rejects.reject(key or "late join", why)
        return new

    def _on_alive(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        alive = sample.kind == zenoh.SampleKind.PUT
        with self.lock:
            if key == keys.SIMD_ALIVE:
                if alive != self.simd_live:
                    self.log.log(logging.INFO if alive else logging.WARNING,
                                 "simd is %s", "up" if alive else
                                 "gone: holding on, waiting for simd to come back")
                self.simd_live = alive
                if alive:  # a restarted simd counts from 1 again
                    self._last_batch_seq = 0
                    for n in self.nodes.values():
                        n.last_sensor_seq = 0
                return
            j = keys.id_of(key)
            if j is None or (j in self.nodes and not alive):
                # a host's own agents live as long as it does: Zenoh tells a token's holder
                # that it went when another session's copy of it goes (measured), which
                # made co-hosted neighbours drop one another for good
                return
            for n in self.nodes.values():
                n.neighbours.alive(j, alive)
            if not alive:
                self.log.warning("agent %d is gone (liveliness)", j)

    # -- receiving a tick ------------------------------------------------------------------
    def _sensors(self, sample: zenoh.Sample) -> tuple[list[Sensor], dict[int, int], bool]:
        """The sensors of this tick from one sample (a batch or a lone sensor), checked:
        (sensors in id order, answered, lockstep)."""
        key = str(sample.key_expr)
        try:
            if self.single:
                s = decode(sample.payload.to_bytes(), Sensor)
                batch = SensorBatch(seq=s.seq, t=s.t, stamp=s.stamp, tick=s.tick,
                                    lockstep=s.lockstep, answered=s.answered, sensors=[s])
            else:
                batch = decode(sample.payload.to_bytes(), SensorBatch)
        except DecodeError as exc:
            self.rejects.reject(key, str(exc))
            return [], {}, False
        out = []
        with self.lock:
            if not self.single:
                if batch.seq <= self._last_batch_seq:
                    self.rejects.reject(key, f"seq {batch.seq} after {self._last_batch_seq}")
                    return [], {}, False
                self._last_batch_seq = batch.seq
            for s in batch.sensors:
                node = self.nodes.get(s.id)
                if node is None:
                    self.rejects.reject(key, f"sensor for id {s.id}")
                elif s.seq <= node.last_sensor_seq:
                    self.rejects.reject(key, f"seq {s.seq} after {node.last_sensor_seq}")
                else:
                    node.last_sensor_seq = s.seq
                    out.append(s)
        return sorted(out, key=lambda s: (s.id, s.tick)), batch.answered, batch.lockstep

    def _sync_subscriptions(self) -> None:
        """Every hosted agent's subscriptions, as its book says at ``self.t`` (lock held).

        Checked once for the host: every hosted book is given the same messages
        (``_add_config``), so one book's change count and topology in force speak for all.
        A host of 50 spent about 45 us of each realtime tick, before its first command,
        asking each agent in turn."""
        book = self.nodes[self.ids[0]].core.book
        key = (book.changes, book.active("topology", self.t))
        if key == self._subs_key:
            return
        self._subs_key = key
        for n in self.nodes.values():
            n.sync_subscriptions(self.t)

    def _wait_for_neighbours(self, nodes: list[AgentNode], answered: dict[int, int]) -> None:
        """Lockstep: wait (bounded) until every live remote in-neighbour's state of the
        previous tick is in (simd says which seq each answered with). Lock held."""
        deadline = time.monotonic() + LOCKSTEP_WAIT
        waiting = nodes
        while True:
            for n in waiting:
                n.drain()
            now = time.monotonic()
            # only the agents still missing a state are drained and asked again: the others
            # have what this tick uses (what they drain later is kept for later ticks)
            waiting = [n for n in waiting if n.neighbours.missing(answered, now)]
            if not waiting or now >= deadline:
                return
            self.lock.wait(0.0002)

    def _tick(self, sensors: list[Sensor], answered: dict[int, int], lockstep: bool,
              arrived: float) -> None:
        """One tick of every agent that got a sensor (at ``arrived``, perf_counter), in two
        passes: each agent's command (``_command``), then every state (``_send_states``).
        Lockstep sends the states at once (the next tick waits for them); realtime shortly
        before the next sensor is due (``_send_states_in_time``)."""
        nodes = self._command(sensors, answered, lockstep)
        if lockstep:
            self._send_states(nodes, True)
        else:
            self._send_states_in_time(nodes, arrived, sensors[-1])

    def _command(self, sensors: list[Sensor], answered: dict[int, int],
                 lockstep: bool) -> list[AgentNode]:
        """Each agent's command (decide), put as soon as its chunk is decided; returns the
        agents decided, in sensor order, whose states are still to send. Realtime: one
        command message per CMD_CHUNK agents, so the first vehicles need not wait for the
        last agent's step. Lockstep: one command message for all (simd waits for every
        command anyway, and each message more is one more wake-up of simd on the tick's
        critical path)."""
        stamp = time.time_ns()
        # a realtime host of several agents batches too: its commands still leave at the
        # yield after each put, and its states, one put per agent, leave together instead
        # of a switch to the transmit thread and back after each (measured: "Threads")
        self.tx_batching.keep(lockstep or not self.single, time.monotonic())
        nodes = [self.nodes[s.id] for s in sensors]
        with self.lock:
            self.t = max(s.t for s in sensors)
            self._sync_subscriptions()
            if lockstep:
                self._wait_for_neighbours(nodes, answered)
        size = len(nodes) if lockstep else CMD_CHUNK
        for k in range(0, len(nodes), size):
            part = nodes[k:k + size]
            with self.lock:
                if not lockstep:  # realtime: what arrived by now, drained chunk by chunk
                    for n in part:
                        n.drain()
                chunk = [n.decide(s, stamp) for n, s in zip(part, sensors[k:k + size],
                                                            strict=True)]
            # commands first: they close the vehicles' loops; neighbours wait for states
            if self.single:
                self.pub_cmd.put(encode(chunk[0]))
            else:
                self._cmd_seq += 1
                self.pub_cmd.put(encode(CommandBatch(seq=self._cmd_seq, t=self.t, stamp=stamp,
                                                     commands=chunk)))
            if not lockstep:  # the command out now, not after the next chunk (measured)
                let_transport_send()
        return nodes

    def _send_states(self, nodes: list[AgentNode], lockstep: bool) -> None:
        """The states of ``nodes`` (decided this tick): reported, published, handed to
        hosted neighbours; in realtime, then what the neighbours sent during the tick is
        taken."""
        with self.lock:
            out = [n.report() for n in nodes]
        for n, st in zip(nodes, out, strict=True):
            n.publish(st, self.cfg.view_every)
        with self.lock:
            for st in out:
                for i in self.listeners.get(st.id, ()):
                    self.nodes[i].hand(st)
            if not lockstep:
                # realtime: what arrived during this tick is taken now, while nobody waits
                # on this host, not between the next sensor and its commands (the link layer
                # takes a state by the tick it was sent at, not by when it was drained).
                # Not in lockstep: it would hold back this tick's states, which a batching
                # host sends only when it blocks (measured: "Threads")
                for n in nodes:
                    n.drain()

    def run(self) -> int:
        self._declare()
        refetch = None
        try:  # the inbox (its wake-ups), once declared, is closed on every way out
            # ask linked peers (the checks below); not linked yet, it runs on and says so
            reached = wait_linked(self.session, lambda: self.stopper.stopped, timeout=3.0)
            linked_at = time.monotonic()
            # before the check below: two agentd of one id started at the same moment both
            # pass it, but not each other's claim
            self.claims = Claims(self.session, [keys.agent_alive(i) for i in self.ids],
                                 self.stopper.event.set)
            self._late_join()
            taken = sorted(keys.id_of(k) for k in held_elsewhere(
                self.session, lambda k: k.startswith(keys.ALIVE_PREFIX + "/agent/") and
                keys.id_of(k) in self.nodes, linked_at, lambda: self.stopper.stopped))
            if taken:
                raise ValueError(
                    f"agent{'s' if len(taken) > 1 else ''} {keys.ids_spec(taken)} already "
                    f"flying at {self.cfg.meeting} (another process holds "
                    f"{keys.agent_alive(taken[0])}): two agents of one id would both command its "
                    f"vehicle; stop that one first, or start other --id")
            self.claims.settle(lambda: self.stopper.stopped)
            self.claims.check(self.cfg.meeting)
            self._declare_role()
            self._declare_tokens()
            refetch = threading.Thread(target=self._refetch_loop, name="late-join", daemon=True)
            refetch.start()
            self.log.info("%s up (meeting point %s%s)", f"agent {self.ids[0]}" if self.single
                          else f"{len(self.ids)} agents {keys.ids_spec(self.ids)}",
                          self.cfg.meeting, "" if reached else ": not reached yet")
            last_wait_log = time.monotonic()
            inbox = self.inbox
            while not self.stopper.stopped:
                sample = inbox.get()
                if sample is None:  # a wake-up: periodic work, then wait again
                    if time.monotonic() - last_wait_log > 5.0 and not self._flying():
                        last_wait_log = time.monotonic()
                        self.log.info("waiting for %s", self._waiting_for())
                    with self.lock:
                        self._sync_subscriptions()
                    continue
                arrived = time.perf_counter()
                sensors, answered, lockstep = self._sensors(sample)
                if not lockstep:
                    # realtime: act on the newest sample only (older ones are late). Lockstep
                    # answers every one in order: simd may send two in one tick (a delayed
                    # sensor falling due) and waits for both.
                    while sensors and (newer := inbox.try_get()) is not None:
                        sensors, answered, lockstep = self._sensors(newer)
                if sensors:
                    self._tick(sensors, answered, lockstep, arrived)
            self.claims.check(self.cfg.meeting)
        finally:
            if self.inbox is not None:
                self.inbox.close()
            if refetch is not None:
                # before the session closes: a query racing the close raised in that thread
                # ("Already mutably borrowed", zenoh-python), a traceback at every stop
                self.stopper.event.set()
                refetch.join(REFETCH_JOIN)
        return 0

    def _send_states_in_time(self, nodes: list[AgentNode], arrived: float,
                             sensor: Sensor) -> None:
        """Realtime: the states of ``nodes``, shortly before the next sensor is due (waiting
        here until then; agentd/pacing.py says why); ``sensor`` is the tick's newest."""
        pacing = self.pacing
        pacing.sensor(arrived, sensor.t, sensor.tick)
        now = time.perf_counter()
        wait = pacing.start_at(now) - now
        if wait > 0.0:
            time.sleep(wait)
        start = time.perf_counter()
        self._send_states(nodes, False)
        pacing.took(time.perf_counter() - start)

    def _flying(self) -> bool:
        return self.simd_live and all(n.last_sensor_seq for n in self.nodes.values())

    def _late_join(self) -> None:
        """Fetch the configuration the fleet already agreed on from its peers."""
        for kind, msgs in fetch_configs(self.session, timeout=0.5).items():
            new = False
            for m in msgs:
                new |= self._add_config(m)
            if new:
                self.log.info("late join: got %s up to version %d", kind, msgs[-1].version)

    def _refetch_loop(self) -> None:
        """While topology, formation or reference is still unknown, ask again, soon: a
        fresh session learns its peers' queryables a moment after it links, and a query sent
        before reaches no one (or nobody is running yet). Off the control thread."""
        while not self.stopper.event.wait(REFETCH):
            with self.lock:  # (not book.active: its memo serves the control loop's t)
                missing = any(not n.core.book.messages[kind]
                              for kind in ("topology", "formation", "reference")
                              for n in self.nodes.values())
            if missing:
                try:
                    self._late_join()
                except (zenoh.ZError, RuntimeError) as exc:
                    if self.stopper.stopped:
                        return  # the session is closing under the query
                    self.log.warning("asking the fleet for its configuration failed (%s); "
                                     "asking again", exc)

    def _known(self, kind: str) -> list:
        """Every message of a kind any hosted agent holds (the fleet's agreed configuration,
        served to late joiners)."""
        with self.lock:
            out = {m.version: m for n in self.nodes.values() for m in n.core.book.messages[kind]}
        return [out[v] for v in sorted(out)]

    def _waiting_for(self) -> str:
        what = []
        sensor_key = keys.sensor(self.ids[0]) if self.single else keys.host_sensor(self.ids)
        if not linked(self.session):
            return (f"the meeting point {self.cfg.meeting} (nobody there: start a fleet with "
                    "'fleet up', or 'fleet router' + 'simd')")
        if not self.simd_live:
            what.append(f"simd (no sensor on {sensor_key}; is a fleet running at "
                        f"{self.cfg.meeting}? start one with 'fleet up' or 'fleet router' + "
                        "'simd')")
        else:
            what.append(f"sensor data on {sensor_key} (does simd have vehicle"
                        f"{'' if self.single else 's'} {keys.ids_spec(self.ids)}? see "
                        "'simd -n')")
        with self.lock:
            books = [n.core.book for n in self.nodes.values()]
            if any(not b.messages["formation"] for b in books):
                what.append("a formation on fleet/formation")
            if any(not b.messages["topology"] for b in books):
                what.append("a topology on fleet/topology")
        return "; ".join(what)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="agentd",
        description="fleetform agents: each reads its vehicle's sensor, listens to its "
                    "in-neighbours' fleet/<j>/state (edges j -> id of fleet/topology), runs "
                    "the backstepping consensus controller and publishes its command and "
                    "fleet/<id>/state (and every 10th state on fleet/<id>/view). One process "
                    "hosts one agent (--id 2) or several (--id 0-9,20), each its own node on "
                    "the bus.")
    p.add_argument("--id", required=True, metavar="IDS",
                   help="the agent id(s) this process runs: 2, or ranges and lists: 0-9,20")
    p.add_argument("--control-hz", type=positive, default=100.0,
                   help="control rate used for the desired-angle rate (default 100)")
    p.add_argument("--controller", default=None, metavar="MODULE:CLASS",
                   help="the controller to fly (docs/controllers.md): a class of the contract "
                        "in fleetform.control.contract, as package.module:Class or "
                        "path/to/file.py:Class (default: the backstepping consensus, "
                        "fleetform.control.controllers:BacksteppingConsensus)")
    p.add_argument("--gains", action="append", default=[], metavar="FILE.toml",
                   help="the controller's options, a TOML file (the default's: "
                        "fleetform.control.backstepping.Gains)")
    p.add_argument("--gain", action="append", default=[], metavar="NAME=VALUE",
                   help="override one option, e.g. --gain att_a1=20 (repeatable)")
    p.add_argument("--view-every", type=int, default=10, metavar="TICKS",
                   help="also publish every TICKS-th state on fleet/<id>/view for viewers "
                        "such as fleet dash (default 10: 10 Hz at 100 Hz control; 0 = off)")
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning"])
    add_zenoh_args(p)
    return p


def run(cfg: AgentSettings) -> int:
    stopper = Stopper()
    with zenoh.open(cfg.zenoh) as session:
        return Host(session, cfg, stopper).run()


def main(argv: list[str] | None = None) -> int:
    return cli_main(lambda args: run(AgentSettings.from_args(args)), build_parser(), argv)


if __name__ == "__main__":
    raise SystemExit(main())
