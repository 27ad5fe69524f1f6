"""``simd``: physics for every vehicle and the fleet's clock.

Each control tick k: publish ``fleet/<id>/sensor`` (tick k) for every vehicle, gather the
``fleet/<id>/cmd`` answers, integrate to tick k+1 with the inputs held. In realtime the
tick is paced by the wall clock (the 1 kHz RK4 steps of one tick are integrated in one
burst) and a command that misses its tick applies from the next; in lockstep tick k+1 comes
only when every live agent answered tick k (or a timeout passed for a silent one).
"""

from __future__ import annotations

import argparse
import queue
import threading
import time
from collections import deque

import numpy as np
import zenoh

from agentd.core import ConfigBook
from bus import keys
from bus.messages import Command, DecodeError, Sensor, SimStatus, decode, encode
from bus.node import (
    Rejects,
    Stopper,
    decode_config,
    fetch_configs,
    run_daemon,
    setup_logging,
    wait_linked,
)
from bus.session import add_zenoh_args, config_from_args, meeting_point
from scenarios import ScenarioError, load
from simd.physics import CommandLinks, Physics, SensorLinks, spawn_from

STATUS_PERIOD = 0.1  # s of wall time between sim/status messages


class SimDaemon:
    def __init__(self, args: argparse.Namespace) -> None:
        self.log = setup_logging("simd", args.log_level)
        self.args = args
        spawn = spawn_from(args.spawn_spec, args.n, args.seed, args.area)
        self.phys = Physics(spawn, control_hz=args.control_hz, physics_hz=args.physics_hz)
        self.lockstep = args.clock == "lockstep"
        self.cmds: queue.SimpleQueue[Command] = queue.SimpleQueue()
        self.last_cmd_seq = [0] * args.n
        self.live: set[int] = set()
        self.joined: set[int] = set()  # agents whose token appeared since the last tick
        self.unresponsive: set[int] = set()  # live agents that missed a lockstep deadline
        self.readmitted = False  # one of them answered again during this tick's wait
        self.live_lock = threading.Lock()
        self.rejects = Rejects(self.log)
        self.stopper = Stopper()
        self.session = zenoh.open(config_from_args(args))
        self.book = ConfigBook()  # simd only uses the faults of it (command links)
        self.book_lock = threading.Lock()
        self.cmd_links = CommandLinks(args.n, self.phys.control_hz)
        self.sensor_links = SensorLinks(args.n)
        self.expected: dict[int, Sensor] = {}  # sensors sent this tick, by vehicle
        self.answered_prev: dict[int, int] = {}  # told to agents: who answered, up to seq
        self.answered_now: dict[int, int] = {}
        self._status_seq = 0
        self.sent = [(0, 0)] * args.n  # per vehicle: (seq, perf ns) of the last sensor sent
        self.latency_us: deque[float] = deque(maxlen=100_000)

    def _on_cmd(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        try:
            c = decode(sample.payload.to_bytes(), Command)
        except DecodeError as exc:
            return self.rejects.reject(key, str(exc))
        if keys.id_of(key) != c.id or not 0 <= c.id < self.phys.n:
            return self.rejects.reject(key, f"command for vehicle {c.id}")
        if c.seq <= self.last_cmd_seq[c.id]:
            return self.rejects.reject(key, f"seq {c.seq} after {self.last_cmd_seq[c.id]}")
        self.last_cmd_seq[c.id] = c.seq
        seq, sent_ns = self.sent[c.id]
        if c.sensor_seq == seq:  # sensor-to-command latency, measured where both ends are
            self.latency_us.append((time.perf_counter_ns() - sent_ns) / 1e3)
        self.cmds.put(c)

    def _on_alive(self, sample: zenoh.Sample) -> None:
        j = keys.id_of(str(sample.key_expr))
        if j is None:
            return
        with self.live_lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.live.add(j)
                self.joined.add(j)
                if 0 <= j < self.phys.n:
                    self.last_cmd_seq[j] = 0  # a restarted agent counts from 1 again
            else:
                self.live.discard(j)

    def _live_agents(self) -> set[int]:
        with self.live_lock:
            return {j for j in self.live if 0 <= j < self.phys.n}

    def _publish_sensors(self, pubs: list[zenoh.Publisher]) -> None:
        """This tick's sensors through their links; remember what each agent must answer."""
        stamp = time.time_ns()
        with self.live_lock:
            joined, self.joined = self.joined, set()
        self.unresponsive -= joined  # a (re)started agent is fed from its first tick
        fresh = []
        for v in range(self.phys.n):
            if v in self.unresponsive:
                # no backlog for a stalled agent: once it answers its last sensor it gets the
                # vehicle's state as it is then (meanwhile its vehicle is in failsafe), not a
                # queue of old ticks it could never catch up with while simd runs on
                continue
            s = self.phys.sensor(v, stamp)
            s.lockstep = self.lockstep
            s.answered = self.answered_prev
            fresh.append(s)
        self.expected = {}
        for s in self.sensor_links.send(fresh, self._faults(), self.phys.t):
            self.expected[s.id] = s
            self.sent[s.id] = (s.seq, time.perf_counter_ns())
            pubs[s.id].put(encode(s))

    def latency_percentiles(self, last: int = 1000) -> tuple[float, float]:
        """p50, p99 of the last ``last`` sensor-to-command latencies, ms."""
        recent = list(self.latency_us)[-last:]
        if not recent:
            return 0.0, 0.0
        p50, p99 = np.percentile(recent, [50, 99]) / 1e3
        return float(p50), float(p99)

    def _publish_status(self, pub: zenoh.Publisher, rtf: float) -> None:
        self._status_seq += 1
        lat = self.latency_percentiles()
        p = self.phys
        pub.put(encode(SimStatus(
            seq=self._status_seq, t=p.t, stamp=time.time_ns(),
            clock="lockstep" if self.lockstep else "realtime", tick=p.tick,
            physics_hz=p.physics_hz, control_hz=p.control_hz, rtf=rtf,
            vehicles=list(range(p.n)), live_agents=sorted(self._live_agents()),
            cmd_latency_p50_ms=lat[0], cmd_latency_p99_ms=lat[1],
            failsafe=[int(v) for v in p.failsafe.nonzero()[0]],
            landed=[int(v) for v in p.landed.nonzero()[0]], rejected=self.rejects.as_dict())))

    def _faults(self):
        with self.book_lock:
            return self.book.active("faults", self.phys.t)

    def _take(self, c: Command) -> None:
        """A command received: through its link, then held from when it is due."""
        self.cmd_links.offer(c, self._faults())
        for due in self.cmd_links.due(self.phys.t):
            self.phys.apply(due)

    def _on_faults(self, sample: zenoh.Sample) -> None:
        try:
            msg = decode_config("faults", sample.payload.to_bytes())
        except DecodeError as exc:
            return self.rejects.reject(str(sample.key_expr), str(exc))
        with self.book_lock:
            self.book.add(msg)

    def _apply_queued(self) -> set[int]:
        """Take every waiting command; the ids that answered a sensor sent this tick."""
        got: set[int] = set()
        while True:
            try:
                c = self.cmds.get_nowait()
            except queue.Empty:
                break
            got |= self._answer(c)
        for due in self.cmd_links.due(self.phys.t):  # delayed ones falling due now
            self.phys.apply(due)
        return got

    def _answer(self, c: Command) -> set[int]:
        self._take(c)
        self.answered_now[c.id] = max(self.answered_now.get(c.id, 0), c.seq)
        s = self.expected.get(c.id)
        if s is not None and c.sensor_seq == s.seq:
            return {c.id}
        if c.id in self.unresponsive and c.sensor_seq == self.sent[c.id][0]:
            self.unresponsive.discard(c.id)  # sensors again from the next tick
            self.readmitted = True
            self.log.info("tick %d: agent %d answers again", self.phys.tick, c.id)
        return set()

    def _gather_lockstep(self) -> dict[int, int]:
        """Wait until every live agent sent a sensor this tick answered it (or timed out).
        Returns, per agent heard this tick, the seq of its last command."""
        got: set[int] = set()
        self.readmitted = paused = False
        deadline = time.monotonic() + self.args.lockstep_timeout
        while not self.stopper.stopped:
            live = self._live_agents()
            waiting = (live & set(self.expected)) - self.unresponsive
            got |= self._apply_queued()
            # done when all answered; with nobody to wait for but stalled agents alive, wait
            # for one of them to answer again rather than run on for nobody
            if waiting <= got and (waiting or self.readmitted
                                   or not (live & self.unresponsive)):
                break
            left = deadline - time.monotonic()
            if left <= 0 and not (got or self.readmitted):
                # nobody answers: the clock pauses rather than fly physics for nobody
                if not paused:
                    self.log.warning("tick %d: no agent answers (waiting for %s); the clock "
                                     "is paused", self.phys.tick, sorted(waiting - got))
                paused = True
                deadline = time.monotonic() + self.args.lockstep_timeout
                continue
            if left <= 0:
                self.unresponsive |= waiting - got
                self.log.warning("tick %d: no command from %s within %.1f s; not waiting "
                                 "for them (their vehicles get no sensor, so go to failsafe) "
                                 "until they answer", self.phys.tick,
                                 sorted(waiting - got), self.args.lockstep_timeout)
                break
            try:
                c = self.cmds.get(timeout=min(left, 0.05))
            except queue.Empty:
                continue
            got |= self._answer(c)
        answered, self.answered_now = self.answered_now, {}
        return answered

    def run(self) -> int:
        sess = self.session
        args = self.args
        self.token = sess.liveliness().declare_token(keys.SIMD_ALIVE)
        self._subs = [
            sess.declare_subscriber(keys.ALL_CMDS, self._on_cmd),
            sess.declare_subscriber(keys.FAULTS, self._on_faults),
            sess.liveliness().declare_subscriber(keys.AGENT_ALIVE, self._on_alive, history=True),
        ]
        sensor_pubs = [sess.declare_publisher(keys.sensor(v), express=True,
                                              priority=zenoh.Priority.REAL_TIME,
                                              congestion_control=zenoh.CongestionControl.BLOCK)
                       for v in range(self.phys.n)]
        status_pub = sess.declare_publisher(keys.SIM_STATUS)
        p = self.phys
        self.log.info("%d vehicles, %s clock, control %.0f Hz, physics %.0f Hz, meeting point %s",
                      p.n, args.clock, p.control_hz, p.physics_hz, meeting_point(args))
        # Publish nothing before the fleet's interest has reached us: a subscriber (recorder,
        # agent) already running must see tick 0 too.
        wait_linked(sess, lambda: self.stopper.stopped, on_wait=lambda: self.log.info(
            "waiting for the meeting point %s", meeting_point(args)))
        # late join: the fault rules already agreed on (asked only once linked to peers, or
        # nobody answers and the command and sensor links would fly without their faults)
        for m in fetch_configs(sess, ["faults"], timeout=0.5)["faults"]:
            with self.book_lock:
                self.book.add(m)
        time.sleep(0.5)
        if self.lockstep:
            # Start deterministically: every vehicle's agent is there before tick 0.
            last_log = 0.0
            while not self.stopper.stopped and len(self._live_agents()) < p.n:
                if time.monotonic() - last_log > 5.0:
                    last_log = time.monotonic()
                    self.log.info("lockstep: waiting for agents %s",
                                  sorted(set(range(p.n)) - self._live_agents()))
                time.sleep(0.02)
        end_tick = round(args.duration * p.control_hz) if args.duration else None
        period = 1.0 / p.control_hz
        t_wall0 = time.monotonic()
        next_tick = t_wall0
        status_at, status_tick, status_wall = t_wall0, p.tick, t_wall0
        while not self.stopper.stopped and (end_tick is None or p.tick < end_tick):
            self._publish_sensors(sensor_pubs)
            now = time.monotonic()
            if now >= status_at:
                rtf = (p.tick - status_tick) * period / max(now - status_wall, 1e-9)
                self._publish_status(status_pub, rtf)
                status_at, status_tick, status_wall = now + STATUS_PERIOD, p.tick, now
            if self.lockstep:
                self.answered_prev = self._gather_lockstep()
            else:
                next_tick += period
                delay = next_tick - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                elif delay < -0.5:  # far behind (machine stalled): do not try to catch up
                    next_tick = time.monotonic()
                self._apply_queued()
            p.advance()
        wall = time.monotonic() - t_wall0
        self._publish_status(status_pub, p.t / max(wall, 1e-9))
        p50, p99 = self.latency_percentiles(len(self.latency_us))
        self.log.info("stopped at t=%.2f s (tick %d) after %.2f s of wall time: %.1fx real "
                      "time; sensor-to-command latency p50 %.3f ms, p99 %.3f ms", p.t, p.tick,
                      wall, p.t / max(wall, 1e-9), p50, p99)
        return 0

    def close(self) -> None:
        self.session.close()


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
    p.add_argument("--seed", type=int, default=None, help="spawn seed")
    p.add_argument("--area", type=float, default=None,
                   help="spawn uniformly in [-area, area]^2 m (default 3)")
    p.add_argument("--clock", choices=["realtime", "lockstep"], default="realtime",
                   help="realtime (wall clock) or lockstep (deterministic, waits for agents)")
    p.add_argument("--control-hz", type=float, default=None, help="sensor/command rate (100)")
    p.add_argument("--physics-hz", type=float, default=None, help="RK4 rate (1000)")
    p.add_argument("--duration", type=float, default=None,
                   help="stop after this many sim seconds (default: run until stopped)")
    p.add_argument("--lockstep-timeout", type=float, default=3.0,
                   help="s of wall time to wait for a live but silent agent in lockstep; it "
                        "is not waited for again until it answers (default 3)")
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning"])
    add_zenoh_args(p)
    return p


def resolve(args: argparse.Namespace) -> argparse.Namespace:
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
    args.n = n
    args.seed = args.seed if args.seed is not None else (sc.fleet.seed if sc else 1)
    args.area = args.area if args.area is not None else (sc.fleet.area if sc else 3.0)
    args.spawn_spec = sc.spawn() if sc else None
    args.control_hz = args.control_hz or (sc.control_hz if sc else 100.0)
    args.physics_hz = args.physics_hz or (sc.physics_hz if sc else 1000.0)
    if args.control_hz <= 0 or args.physics_hz < args.control_hz:
        raise ValueError("need 0 < --control-hz <= --physics-hz")
    if args.area <= 0:
        raise ValueError("--area must be > 0")
    return args


def main(argv: list[str] | None = None) -> int:
    return run_daemon(lambda args: SimDaemon(resolve(args)), build_parser(), argv)


if __name__ == "__main__":
    raise SystemExit(main())
