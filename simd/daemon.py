"""``simd``: physics for every vehicle and the fleet's clock.

Each control tick k: publish ``fleet/<id>/sensor`` (tick k) for every vehicle, gather the
``fleet/<id>/cmd`` answers, integrate to tick k+1 with the inputs held. In realtime the
tick is paced by the wall clock (the 1 kHz RK4 steps of one tick are integrated in one
burst) and a command that misses its tick applies from the next; in lockstep tick k+1 comes
only when the lockstep clock (simd/clock.py) says every live agent answered tick k.
"""

from __future__ import annotations

import argparse
import itertools
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import zenoh

from fleetform.bus import keys
from fleetform.bus.argtypes import positive, seed
from fleetform.bus.messages import (
    STATUS_PERIOD,
    Command,
    CommandBatch,
    ConfigMessage,
    DecodeError,
    Faults,
    Sensor,
    SensorBatch,
    SimStatus,
    VehicleSnapshot,
    decode,
    encode,
)
from fleetform.bus.node import (
    Claims,
    Inbox,
    KeyRoutes,
    Rejects,
    Stopper,
    TransmitBatching,
    ask_all,
    cli_main,
    decode_config,
    fetch_configs,
    held_elsewhere,
    let_transport_send,
    setup_logging,
    wait_linked,
    wait_queryable,
)
from fleetform.bus.session import add_zenoh_args, config_from_args, meeting_point
from fleetform.bus.signing import profile_verifier
from fleetform.control.failsafe import LevelDescent
from fleetform.scenarios.book import ConfigBook
from fleetform.scenarios.scenario import ScenarioError, load
from fleetform.simd.clock import LockstepClock, Verdict
from fleetform.simd.physics import CommandLinks, Physics, SensorLinks, spawn_from

SILENT_AFTER = 0.5  # s of wall time without a command from a fed, live agent: "silent"
READY_WAIT = 2.0  # s at most to wait for the fleet's subscriptions before tick 0
ROUTE_WAIT = 1.0  # s at most to wait for live agents' queryables before asking them
TOKEN_WAIT = 0.3  # s at most to wait for any agent's token (none: nobody to ask)
CMD_KEYS_KEPT = 4096  # host command keys whose ids are remembered (as KeyRoutes bounds its own)


@dataclass
class SimSettings:
    """What ``simd`` runs with: its command line, completed from a scenario."""

    n: int
    seed: int
    area: float
    spawn: dict[int, tuple[float, float]] | None
    control_hz: float
    physics_hz: float
    lockstep: bool
    duration: float | None
    lockstep_timeout: float
    fresh: bool
    log_level: str
    zenoh: zenoh.Config
    meeting: str
    # a secured fleet's check of the operator's signature (bus/signing.py), else None
    verify_config: Callable[[ConfigMessage], str | None] | None = None

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> SimSettings:
        """Fill unset options from the scenario, then defaults; validate."""
        sc = None
        if args.scenario:
            try:
                sc = load(args.scenario)
            except ScenarioError as exc:
                raise ValueError(str(exc)) from None
        n = args.n if args.n is not None else (sc.fleet.n if sc and sc.fleet.n else 3)
        if n < 1:
            raise ValueError(f"-n must be >= 1, got {n}")
        default_hz = (sc.control_hz, sc.physics_hz) if sc else (100.0, 1000.0)
        control_hz = args.control_hz if args.control_hz is not None else default_hz[0]
        physics_hz = args.physics_hz if args.physics_hz is not None else default_hz[1]
        if control_hz <= 0 or physics_hz < control_hz:
            raise ValueError("need 0 < --control-hz <= --physics-hz")
        area = args.area if args.area is not None else (sc.fleet.area if sc else 3.0)
        if area <= 0:
            raise ValueError("--area must be > 0")
        if args.duration is not None and not args.duration > 0:
            raise ValueError(f"--duration must be > 0, got {args.duration}")
        zconf = config_from_args(args, "simd")  # checks the profile first
        return cls(n=n, seed=args.seed if args.seed is not None else (sc.fleet.seed if sc else 1),
                   area=area, spawn=sc.spawn() if sc else None, control_hz=control_hz,
                   physics_hz=physics_hz, lockstep=args.clock == "lockstep",
                   duration=args.duration, lockstep_timeout=args.lockstep_timeout,
                   fresh=args.fresh,
                   log_level=args.log_level, zenoh=zconf, meeting=meeting_point(args),
                   verify_config=profile_verifier(args.secure))


class Sim:
    """simd on an open session: every zenoh entity is declared in ``_declare``."""

    def __init__(self, session: zenoh.Session, cfg: SimSettings, stopper: Stopper) -> None:
        self.cfg = cfg
        self.session = session
        self.stopper = stopper
        self.log = setup_logging("simd", cfg.log_level)
        spawn = spawn_from(cfg.spawn, cfg.n, cfg.seed, cfg.area)
        self.phys = Physics(spawn, control_hz=cfg.control_hz, physics_hz=cfg.physics_hz,
                            failsafe=LevelDescent(control_hz=cfg.control_hz))
        self.clock = LockstepClock(timeout=cfg.lockstep_timeout)
        self.lock = threading.Lock()  # clock, command links, hosts: callbacks and the loop
        self.last_cmd_seq = [0] * cfg.n
        self.rejects = Rejects(self.log)
        # simd only uses the faults of it (command and sensor links)
        self.book = ConfigBook(verify=cfg.verify_config)
        self.cmd_links = CommandLinks(cfg.n)
        self.sensor_links = SensorLinks()
        self.answered_prev: dict[int, int] = {}  # told to agents: who answered, up to seq
        self.hosts: dict[str, tuple[int, ...]] = {}  # live hosts of several agents, by name
        self.host_of: dict[int, str] = {}  # vehicle -> its host's name
        self.host_pubs: dict[str, zenoh.Publisher] = {}
        self._host_seq: dict[str, int] = {}
        self._cmd_ids: dict[str, frozenset[int]] = {}  # command key -> ids it may carry
        self._status_seq = 0
        self.resumed: list[int] = []
        self.claims: Claims | None = None  # declared once linked (_wait_ready)
        self.last_heard = [0.0] * cfg.n  # wall time of each vehicle's last command
        self.fed_since = [0.0] * cfg.n  # wall time simd started feeding it (0: not fed)
        self.sent = [(0, 0)] * cfg.n  # per vehicle: (seq, perf ns) of the last sensor sent
        self.latency_us: deque[float] = deque(maxlen=100_000)

    # -- zenoh entities ------------------------------------------------------------------
    def _declare(self) -> None:
        sess = self.session
        self.routes = KeyRoutes(sess)
        self.tx_batching = TransmitBatching()
        self.token: zenoh.LivelinessToken | None = None  # once linked: _wait_ready
        self.inbox: Inbox | None = None  # lockstep, once it holds the role: _declare_commands
        self._subs = [
            sess.declare_subscriber(keys.FAULTS, self._on_faults),
            sess.liveliness().declare_subscriber(keys.HOST_ALIVE, self._on_host, history=True),
            sess.liveliness().declare_subscriber(keys.AGENT_ALIVE, self._on_alive, history=True),
        ]
        self.sensor_pubs = [self._sensor_publisher(keys.sensor(v)) for v in range(self.phys.n)]
        self.status_pub = sess.declare_publisher(keys.SIM_STATUS)

    def _declare_commands(self) -> None:
        """The command subscription, once this process holds the simd role. A lockstep
        simd's is a FIFO its loop drains, and a full one holds up the agents (their puts
        block, as Zenoh delivers every message): a second simd declared it at start-up,
        took nothing from it while it checked, and stalled the fleet, its own check too
        (its receive thread blocked behind the commands). Before the token, so that the
        agents know it before the first sensor."""
        if self.cfg.lockstep:
            # received on the loop's own thread: no hand-off on the lockstep's critical path
            self.inbox = Inbox(self.session, keys.ALL_CMDS, wake_key="fleet/simd/cmd",
                               wake_every=0.05, size=1 << 14)
        else:
            self._subs.append(self.session.declare_subscriber(keys.ALL_CMDS, self._receive))

    def _sensor_publisher(self, key: str) -> zenoh.Publisher:
        # not express, as commands (docs/architecture.md, "Threads")
        return self.session.declare_publisher(key, priority=zenoh.Priority.REAL_TIME,
                                              congestion_control=zenoh.CongestionControl.BLOCK)

    # -- what arrives (zenoh callbacks, or the lockstep loop's inbox) -----------------------
    def _receive(self, sample: zenoh.Sample) -> None:
        """A command, or a host's batch of them: each checked, timed, counted by the clock
        and put through its link."""
        key = str(sample.key_expr)
        self.routes.seen(key)  # fleet/*/cmd is a wildcard: each key declared once
        part = key.split("/")[1]
        now = time.perf_counter_ns()
        try:
            lone = keys.id_part(part)
            if lone is not None:
                cmds = [decode(sample.payload.to_bytes(), Command)]
                allowed = frozenset((lone,))
            else:
                allowed = self._cmd_ids.get(key)
                if allowed is None:
                    ids = keys.host_ids(part)  # fleet/01/cmd, fleet/1-1/cmd: nobody's
                    if ids is None:
                        raise ValueError(f"{part!r} names no agent or host")
                    allowed = frozenset(ids)
                    if len(self._cmd_ids) < CMD_KEYS_KEPT:  # a peer inventing keys: no more
                        self._cmd_ids[key] = allowed
                cmds = decode(sample.payload.to_bytes(), CommandBatch).commands
        except (DecodeError, ValueError) as exc:
            return self.rejects.reject(key, str(exc))
        with self.lock:
            faults = self.book.active("faults", self.phys.t)
            for c in cmds:
                self._command(c, key, allowed, faults, now)

    def _command(self, c: Command, key: str, allowed: frozenset[int], faults: Faults | None,
                 now_ns: int) -> None:
        if c.id not in allowed or not 0 <= c.id < self.phys.n:
            return self.rejects.reject(key, f"command for vehicle {c.id}")
        if c.seq <= self.last_cmd_seq[c.id]:
            return self.rejects.reject(key, f"seq {c.seq} after {self.last_cmd_seq[c.id]}")
        self.last_cmd_seq[c.id] = c.seq
        self.last_heard[c.id] = time.monotonic()
        seq, sent_ns = self.sent[c.id]
        if c.sensor_seq == seq:  # sensor-to-command latency, measured where both ends are
            self.latency_us.append((now_ns - sent_ns) / 1e3)
        if self.clock.answer(c.id, c.seq, c.sensor_seq):
            self.log.info("tick %d: agent %d answers again", self.phys.tick, c.id)
        self.cmd_links.offer(c, faults)

    def _on_alive(self, sample: zenoh.Sample) -> None:
        j = keys.id_of(str(sample.key_expr))
        if j is None:
            return
        up = sample.kind == zenoh.SampleKind.PUT
        with self.lock:
            self.clock.alive(j, up)
            if up and 0 <= j < self.phys.n:
                self.last_cmd_seq[j] = 0  # a restarted agent counts from 1 again
                self.fed_since[j] = 0.0  # silent only once fed again and not answering

    def _on_host(self, sample: zenoh.Sample) -> None:
        """A host of several agents came or went: batch its sensors, or stop batching."""
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        ids = keys.host_ids(name)  # never 0-01: its batches would go to a key no host reads
        if ids is None:
            return self.rejects.reject(str(sample.key_expr), "not a host of agent ids")
        with self.lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.hosts[name] = ids
                for v in ids:
                    if self.host_of.get(v, name) != name:
                        self.log.warning("vehicle %d claimed by two hosts (%s, %s)", v,
                                         self.host_of[v], name)
                    self.host_of[v] = name
            else:
                self.hosts.pop(name, None)
                for v in ids:
                    if self.host_of.get(v) == name:
                        del self.host_of[v]

    def _on_faults(self, sample: zenoh.Sample) -> None:
        try:
            msg = decode_config("faults", sample.payload.to_bytes())
        except DecodeError as exc:
            return self.rejects.reject(str(sample.key_expr), str(exc))
        with self.lock:
            why = self.book.add(msg)
        if why:
            self.rejects.reject(str(sample.key_expr), why)

    # -- the tick ------------------------------------------------------------------------
    def _live_agents(self) -> set[int]:
        with self.lock:
            return {j for j in self.clock.live if 0 <= j < self.phys.n}

    def _host_publisher(self, name: str) -> zenoh.Publisher:
        pub = self.host_pubs.get(name)
        if pub is None:
            pub = self.host_pubs[name] = self._sensor_publisher(f"fleet/{name}/sensor")
        return pub

    def _publish_sensors(self) -> None:
        """This tick's sensors through their links, to the agents the clock feeds: one
        message per host of several agents, one per lone agent."""
        stamp = time.time_ns()
        self.tx_batching.keep(self.cfg.lockstep, time.monotonic())
        p = self.phys
        with self.lock:
            fed = self.clock.start_tick(range(p.n), time.monotonic())
            faults = self.book.active("faults", p.t)
            host_of = dict(self.host_of)
        fresh = p.sensors(fed, stamp, self.cfg.lockstep)
        batches: dict[str, list[Sensor]] = {}
        due = self.sensor_links.send(fresh, faults, p.t)
        with self.lock:
            for s in due:
                self.clock.sent(s.id, s.seq)
        now = time.monotonic()
        for s in due:
            if not self.fed_since[s.id]:
                self.fed_since[s.id] = now
            host = host_of.get(s.id)
            if host is not None:
                batches.setdefault(host, []).append(s)
                continue
            s.answered = self.answered_prev
            self.sent[s.id] = (s.seq, time.perf_counter_ns())
            self._put_sensors(self.sensor_pubs[s.id], encode(s))
        for host, sensors in batches.items():
            seq = self._host_seq[host] = self._host_seq.get(host, 0) + 1
            batch = SensorBatch(seq=seq, t=p.t, stamp=stamp, tick=p.tick,
                                lockstep=self.cfg.lockstep, answered=self.answered_prev,
                                sensors=sensors)
            sent_ns = time.perf_counter_ns()
            for s in sensors:
                self.sent[s.id] = (s.seq, sent_ns)
            self._put_sensors(self._host_publisher(host), encode(batch))

    def _put_sensors(self, pub: zenoh.Publisher, payload: bytes) -> None:
        """Put a sensor message; in realtime, let the transmit thread send it before the
        next one is built (``let_transport_send``)."""
        pub.put(payload)
        if not self.cfg.lockstep:
            let_transport_send()

    def _apply_due(self) -> None:
        """Hold the commands falling due now (delayed ones too)."""
        with self.lock:
            for due in self.cmd_links.due(self.phys.t):
                self.phys.apply(due)

    def _gather_lockstep(self) -> None:
        """Until the clock ends the tick: every live agent sent a sensor answered it, or a
        silent one was dropped. Nobody answering pauses it. Commands are received here, on
        this thread."""
        assert self.inbox is not None
        while not self.stopper.stopped:
            self._apply_due()
            with self.lock:
                poll = self.clock.poll(time.monotonic())
            if poll.verdict is Verdict.ADVANCE:
                break
            if poll.verdict is Verdict.DROP:
                self.log.warning("tick %d: no command from %s within %.1f s; not waiting "
                                 "for them (their vehicles get no sensor, so go to failsafe) "
                                 "until they answer", self.phys.tick, sorted(poll.dropped),
                                 self.cfg.lockstep_timeout)
                break
            if poll.verdict is Verdict.PAUSE:
                self.log.warning("tick %d: no agent answers (waiting for %s); the clock "
                                 "is paused", self.phys.tick, sorted(poll.waiting))
            sample = self.inbox.get()  # a command, or a wake-up within 50 ms
            while sample is not None:
                self._receive(sample)
                sample = self.inbox.try_get()
        with self.lock:
            self.answered_prev = self.clock.end_tick()

    def latency_percentiles(self, last: int = 1000) -> tuple[float, float]:
        """p50, p99 of the last ``last`` sensor-to-command latencies, ms."""
        # the newest ``last`` from the right end: copying all 100 000 first cost ms, 10 times
        # a second. Under the lock: realtime commands append from Zenoh's threads, and a
        # deque that grows while iterated raises (it stopped simd once at N = 100)
        with self.lock:
            recent = list(itertools.islice(reversed(self.latency_us), last))
        if not recent:
            return 0.0, 0.0
        p50, p99 = np.percentile(recent, [50, 99]) / 1e3
        return float(p50), float(p99)

    def _publish_status(self, rtf: float, latency_over: int = 1000) -> None:
        """sim/status; latency percentiles over the last ``latency_over`` samples."""
        self._status_seq += 1
        lat = self.latency_percentiles(latency_over)
        p = self.phys
        with self.lock:
            failsafe = [int(v) for v in p.failsafe.nonzero()[0]]
            landed = [int(v) for v in p.landed.nonzero()[0]]
            live = {j for j in self.clock.live if 0 <= j < p.n}
        now = time.monotonic()
        silent = [v for v in sorted(live) if self.fed_since[v] and now - max(
            self.last_heard[v], self.fed_since[v]) > SILENT_AFTER]
        self.status_pub.put(encode(SimStatus(
            seq=self._status_seq, t=p.t, stamp=time.time_ns(),
            clock="lockstep" if self.cfg.lockstep else "realtime", tick=p.tick,
            physics_hz=p.physics_hz, control_hz=p.control_hz, rtf=rtf,
            vehicles=list(range(p.n)), live_agents=sorted(self._live_agents()),
            cmd_latency_p50_ms=lat[0], cmd_latency_p99_ms=lat[1], failsafe=failsafe,
            landed=landed, rejected=self.rejects.as_dict(), silent=silent,
            resumed=self.resumed)))

    def _wait_ready(self) -> None:
        """Publish nothing before the fleet can hear it: linked to a peer; in lockstep, every
        vehicle's agent up before tick 0; the fault rules already agreed on fetched (asked
        once the agents are there to answer, or the sensor and command links could fly
        without their faults); the subscriptions of the agents up so far arrived."""
        cfg, p = self.cfg, self.phys
        wait_linked(self.session, lambda: self.stopper.stopped, on_wait=lambda: self.log.info(
            "waiting for the meeting point %s", cfg.meeting))
        linked = time.monotonic()
        # two simds started at the same moment both pass the check below, but not each
        # other's claim: the later one stops, before its first sensor if it can
        self.claims = Claims(self.session, [keys.SIMD_ALIVE], self.stopper.event.set)
        if cfg.lockstep:
            last_log = 0.0
            while not self.stopper.stopped and len(self._live_agents()) < p.n:
                if time.monotonic() - last_log > 5.0:
                    last_log = time.monotonic()
                    self.log.info("lockstep: waiting for agents %s",
                                  sorted(set(range(p.n)) - self._live_agents()))
                time.sleep(0.02)
        self._wait_routed(lambda _live: [keys.FAULTS])  # agents (or fleet up) answer
        # another simd's token: asked once the agents' tokens were seen (lockstep), so this
        # session's liveliness queries reach the fleet; before any sensor, so none is fed twice
        if held_elsewhere(self.session, lambda k: k == keys.SIMD_ALIVE, linked,
                          lambda: self.stopper.stopped):
            raise ValueError(f"a simd already runs at {cfg.meeting} (another process holds "
                             f"{keys.SIMD_ALIVE}): two would both feed every vehicle's agent; "
                             "stop that one first")
        self.claims.settle(lambda: self.stopper.stopped)
        self.claims.check(cfg.meeting)
        self._declare_commands()
        self.token = self.session.liveliness().declare_token(keys.SIMD_ALIVE)
        for m in fetch_configs(self.session, ["faults"], timeout=0.5)["faults"]:
            with self.lock:
                why = self.book.add(m)
            if why:
                self.rejects.reject("late join", why)
        if not cfg.fresh:
            self._resume()
        if self.book.messages["faults"]:
            self.log.info("fault rules up to version %d held",
                          self.book.messages["faults"][-1].version)
        # an agent's (or a recorder's) subscriptions travel ahead of its token: once the
        # token is seen, wait (bounded) until they have reached us, so each sees tick 0
        recorder = any(r.ok is not None for r in self.session.liveliness().get(
            keys.ALL_RECORDERS, timeout=0.3))
        deadline = time.monotonic() + READY_WAIT
        while not self.stopper.stopped and time.monotonic() < deadline:
            want = range(p.n) if recorder else sorted(self._live_agents())
            with self.lock:
                host_of = dict(self.host_of)
            pubs = [self._host_publisher(host_of[v]) if v in host_of else self.sensor_pubs[v]
                    for v in want]
            if all(pub.matching_status.matching for pub in pubs):
                break
            time.sleep(0.005)

    def _wait_routed(self, keys_of: Callable[[set[int]], list[str]]) -> None:
        """Before asking the agents: if any is alive (its token seen, briefly waited for),
        wait until a queryable on each of ``keys_of(live agents)`` is known here, bounded;
        else ask at once."""
        deadline = time.monotonic() + TOKEN_WAIT
        while not self._live_agents() and time.monotonic() < deadline:
            time.sleep(0.01)
        live = self._live_agents()
        if live:
            wait_queryable(self.session, keys_of(live), ROUTE_WAIT)

    def _ask_snapshots(self) -> dict[int, VehicleSnapshot]:
        return {snap.id: snap for snap in ask_all(
            self.session, keys.ALL_VEHICLES, VehicleSnapshot, 0.5,
            own_key=lambda s: keys.vehicle(s.id), on_reject=self.rejects.reject)}

    def _resume(self) -> None:
        """A restarted simd: continue every vehicle whose agent still knows it from where it
        was (its agent's last sensor and command), the clock at their newest tick; the rest
        start on the ground."""
        self._wait_routed(lambda live: [keys.vehicle(j) for j in sorted(live)])
        snaps = self._ask_snapshots()
        # some agents answered: this is a restart. Ask again (briefly) while a live agent's
        # answer is missing; its queryable may be routed a moment after the first ones.
        deadline = time.monotonic() + ROUTE_WAIT
        while snaps and not self._live_agents() <= snaps.keys() and \
                time.monotonic() < deadline:
            time.sleep(0.05)
            snaps.update(self._ask_snapshots())
        if not snaps:
            return
        with self.lock:
            self.resumed = self.phys.resume(snaps.values())
        self.log.info("resumed vehicles %s from their agents at t=%.2f s (tick %d); %s",
                      self.resumed, self.phys.t, self.phys.tick,
                      f"vehicles {sorted(set(range(self.phys.n)) - set(self.resumed))} start "
                      "on the ground" if len(self.resumed) < self.phys.n else "all of them")

    def run(self) -> int:
        self._declare()
        try:
            return self._run()
        finally:
            if self.inbox is not None:
                self.inbox.close()

    def _run(self) -> int:
        cfg, p = self.cfg, self.phys
        self.log.info("%d vehicles, %s clock, control %.0f Hz, physics %.0f Hz, meeting point %s",
                      p.n, "lockstep" if cfg.lockstep else "realtime", p.control_hz,
                      p.physics_hz, cfg.meeting)
        p.warm_up()  # not in the first tick's time (the real-time factor counts from it)
        self._wait_ready()
        end_tick = round(cfg.duration * p.control_hz) if cfg.duration else None
        period = 1.0 / p.control_hz
        t_wall0 = time.monotonic()
        next_tick = t_wall0
        status_at, status_tick, status_wall = t_wall0, p.tick, t_wall0
        while not self.stopper.stopped and (end_tick is None or p.tick < end_tick):
            self._publish_sensors()
            now = time.monotonic()
            if now >= status_at:
                rtf = (p.tick - status_tick) * period / max(now - status_wall, 1e-9)
                self._publish_status(rtf)
                status_at, status_tick, status_wall = now + STATUS_PERIOD, p.tick, now
            if cfg.lockstep:
                self._gather_lockstep()
            else:
                next_tick += period
                delay = next_tick - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                elif delay < -0.5:  # far behind (machine stalled): do not try to catch up
                    next_tick = time.monotonic()
                self._apply_due()
                with self.lock:
                    self.clock.end_tick()
            with self.lock:
                p.advance()
        if self.claims is not None:
            self.claims.check(cfg.meeting)
        wall = time.monotonic() - t_wall0
        # the last status speaks for the whole run: its speed and every latency sample
        self._publish_status(p.t / max(wall, 1e-9), latency_over=len(self.latency_us))
        p50, p99 = self.latency_percentiles(len(self.latency_us))
        latency = (f"sensor-to-command latency p50 {p50:.3f} ms, p99 {p99:.3f} ms"
                   if self.latency_us else "no command answered a sensor")
        self.log.info("stopped at t=%.2f s (tick %d) after %.2f s of wall time: %.1fx real "
                      "time; %s", p.t, p.tick, wall, p.t / max(wall, 1e-9), latency)
        return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="simd",
        description="fleetform physics: the paper's quadrotor model (eq. 3, RK4) for every "
                    "vehicle; publishes fleet/<id>/sensor and sim/status, applies "
                    "fleet/<id>/cmd. Vehicles start on the ground; one that hears no command "
                    "for 0.5 s descends and lands.")
    p.add_argument("-n", type=int, default=None, help="number of vehicles (default: the "
                   "scenario's, else 3)")
    p.add_argument("--scenario", metavar="NAME|FILE",
                   help="take fleet size, spawn, seed and rates from a scenario")
    p.add_argument("--seed", type=seed, default=None, help="spawn seed")
    p.add_argument("--area", type=positive, default=None,
                   help="spawn uniformly in [-area, area]^2 m (default 3)")
    p.add_argument("--clock", choices=["realtime", "lockstep"], default="realtime",
                   help="realtime (wall clock) or lockstep (deterministic, waits for agents)")
    p.add_argument("--control-hz", type=positive, default=None,
                   help="sensor/command rate (100)")
    p.add_argument("--physics-hz", type=positive, default=None, help="RK4 rate (1000)")
    p.add_argument("--duration", type=float, default=None,
                   help="stop after this many sim seconds (default: run until stopped)")
    p.add_argument("--lockstep-timeout", type=positive, default=3.0,
                   help="s of wall time to wait for a live but silent agent in lockstep; it "
                        "is not waited for again until it answers (default 3)")
    p.add_argument("--fresh", action="store_true",
                   help="start every vehicle on the ground at its spawn point, even if running "
                        "agents remember where their vehicles were (by default a restarted simd "
                        "continues each vehicle from its agent's last snapshot)")
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning"])
    add_zenoh_args(p)
    return p


def run(cfg: SimSettings) -> int:
    stopper = Stopper()
    with zenoh.open(cfg.zenoh) as session:
        return Sim(session, cfg, stopper).run()


def main(argv: list[str] | None = None) -> int:
    return cli_main(lambda args: run(SimSettings.from_args(args)), build_parser(), argv)


if __name__ == "__main__":
    raise SystemExit(main())
